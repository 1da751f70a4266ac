"""The README is a short guide whose commands run as written: the cheap ones are run here."""

import re
import shlex
import shutil
import subprocess
import sys

import pytest

from procs import REPO
from report_fixtures import tiny_model_file
from sim_fixtures import write_default_calibration

README = REPO / "README.md"
MAX_LINES = 350
WORKSHOP_WORDS = re.compile(r"issue \d+|\b(first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth) pass"
                            r"|\bsession\b|\bhelper\b", re.I)


def readme_commands() -> list:
    """Every ``python -m robot_app ...`` line of the README's bash blocks, comments removed."""
    blocks = re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S)
    lines = [line.split(" #")[0].strip() for block in blocks for line in block.splitlines()]
    return [shlex.split(line) for line in lines if line.startswith("python -m robot_app")]


def run(argv, cwd, timeout_s=300) -> subprocess.CompletedProcess:
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, *argv[1:]], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout_s)


def test_readme_is_a_short_guide_in_plain_words():
    text = README.read_text()
    assert len(text.splitlines()) <= MAX_LINES
    for doc in [README, *sorted((REPO / "docs").glob("*.md"))]:
        found = WORKSHOP_WORDS.findall(doc.read_text())
        assert not found, f"{doc.name}: {found}"
    assert "arXiv:2309.08849" in text and "LASA" in text


def test_readme_links_point_at_files_that_exist():
    for target in re.findall(r"\]\(([^)#]+)\)", README.read_text()):
        if not target.startswith("http"):
            assert (REPO / target).exists(), target


def test_readme_help_commands_run():
    helps = [c for c in readme_commands() if "--help" in c]
    assert helps, "the README shows how to get help"
    for argv in helps:
        proc = run(argv, REPO)
        assert proc.returncode == 0 and "usage:" in proc.stdout, (argv, proc.stderr)


def test_readme_learn_lasa_and_report_commands_run(tmp_path):
    commands = readme_commands()
    learns = [c for c in commands if c[3:4] == ["learn"] and "--lasa" in c]
    reports = [c for c in commands if c[3:4] == ["report"]]
    assert learns and reports
    for folder in ("models", "runs", "calibration"):
        (tmp_path / folder).mkdir()
    for argv in learns:
        proc = run(argv, tmp_path)
        assert proc.returncode == 0, (argv, proc.stderr[-2000:])
        assert "certificate: PASSED" in proc.stdout
    for argv in reports:  # each names a run folder: make a short real run there first
        folder = tmp_path / argv[4]
        calibration = write_default_calibration(tmp_path / "calibration" / "board.json")
        made = run(["python", "-m", "robot_app", "execute", str(tiny_model_file(tmp_path / "tiny.pt")),
                    "--allow-uncertified", "--start", "0.05,0.0", "--time-limit", "1", "--no-video", "--no-report", "--quiet",
                    "--calibration", str(calibration), "--runs-dir", str(folder.parent), "--name", folder.name],
                   tmp_path)
        assert made.returncode == 0, made.stderr[-2000:]
        assert not (folder / "report.html").exists()
        proc = run(argv, tmp_path)
        assert proc.returncode == 0, (argv, proc.stderr[-2000:])
        assert (folder / "report.html").stat().st_size > 1000


@pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")
def test_generated_folders_are_ignored_but_keep_their_readme():
    paths = ["demos/GShape/demo_000.npz", "models/GShape.pt", "calibration/board.json", "runs/demo_GShape/log.npz"]
    proc = subprocess.run(["git", "check-ignore", *paths], cwd=REPO, capture_output=True, text=True)
    assert proc.stdout.split() == paths
    for keep in ("demos/README.md", "models/README.md", "calibration/README.md"):
        assert subprocess.run(["git", "check-ignore", "-q", keep], cwd=REPO).returncode == 1, keep
