"""A model file's certificate is tied to its weights; its sizes are bounded before anything is built;
`learn` and `calibrate` never replace a file (or a sidecar) unasked, even when two run at once."""

import io
import subprocess

import pytest
import torch
from procs import cli
from test_learn_cli import write_skill

from robot_app.board_model import load_board_model
from robot_app.cli import main
from robot_app.ds import load_model
from robot_app.errors import UserError
from robot_app.io.models import DIGEST_KEY

# A tiny fit: a few seconds with its certificate; enough to tell one model from another.
TINY = ["--set", "model.width=16", "--set", "model.n_width=16", "--set", "model.blocks=1",
        "--set", "train.warmup_iterations=20", "--iterations", "40", "--set", "train.min_iterations=0", "--quiet"]


@pytest.fixture(scope="module")
def skill(tmp_path_factory):
    return write_skill(tmp_path_factory.mktemp("skill") / "demos" / "stroke")


@pytest.fixture(scope="module")
def tiny(skill):
    out = skill.parents[1] / "models" / "tiny.pt"
    assert main(["learn", str(skill), "-o", str(out), *TINY]) == 0
    return out


def _edited(src, dst, edit):
    d = torch.load(src, weights_only=True)
    edit(d)
    buf = io.BytesIO()
    torch.save(d, buf)
    dst.write_bytes(buf.getvalue())
    return dst


def _one_line(capsys):
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


# ----- the certificate --------------------------------------------------------------------------
def test_a_saved_certificate_carries_the_digest_of_its_weights(tiny):
    model = load_model(tiny)
    assert len(model.certificate[DIGEST_KEY]) == 64 and isinstance(model.certificate["passed"], bool)


def test_one_changed_weight_is_refused_until_certified_again(tiny, tmp_path, capsys):
    def nudge(d):
        name = next(iter(d["state_dict"]))
        d["state_dict"][name].view(-1)[0] += 1e-9

    bad = _edited(tiny, tmp_path / "nudged.pt", nudge)
    with pytest.raises(UserError, match=r"nudged.pt: weights changed since certification: run "
                                         r"`python -m robot_app certify .*nudged.pt`"):
        load_model(bad)
    code = main(["certify", str(bad)])
    assert code in (0, 1) and f"wrote {bad}" in capsys.readouterr().out
    again = load_model(bad)  # certified anew: loads, and the certificate is of these weights
    assert again.certificate[DIGEST_KEY] != load_model(tiny).certificate[DIGEST_KEY]
    assert (code == 0) == again.certificate["passed"]


@pytest.mark.parametrize("value, match", [("no", "certificate 'passed' is 'no', not true or false"),
                                          (1, "certificate 'passed' is '1', not true or false"),
                                          (None, "not true or false")])
def test_passed_must_be_a_real_bool(tiny, tmp_path, value, match):
    bad = _edited(tiny, tmp_path / "p.pt", lambda d: d["certificate"].__setitem__("passed", value))
    with pytest.raises(UserError, match=match):
        load_model(bad)


def test_flipping_passed_breaks_the_digest(tiny, tmp_path):
    bad = _edited(tiny, tmp_path / "flip.pt",
                  lambda d: d["certificate"].__setitem__("passed", not d["certificate"]["passed"]))
    with pytest.raises(UserError, match="weights changed since certification"):
        load_model(bad)


def test_a_certificate_without_digest_counts_as_uncertified(tiny, tmp_path, capsys):
    old = _edited(tiny, tmp_path / "old.pt", lambda d: d["certificate"].pop(DIGEST_KEY))
    load_model(old)  # readable (a file of an older version) ...
    with pytest.raises(UserError, match="not tied to its weights .* run `python -m robot_app certify"):
        load_board_model(old, allow_uncertified=False)  # ... but not run as certified
    load_board_model(old, allow_uncertified=True)
    main(["certify", str(old)])
    assert DIGEST_KEY in load_model(old).certificate
    capsys.readouterr()


def test_certify_a_model_whose_demos_are_gone_is_one_line(tiny, tmp_path, capsys):
    lost = _edited(tiny, tmp_path / "lost.pt", lambda d: d["provenance"].__setitem__("source", str(tmp_path / "x")))
    assert main(["certify", str(lost)]) == 2
    assert "are not found" in _one_line(capsys)


# ----- sizes bounded before anything is built ---------------------------------------------------
@pytest.mark.parametrize("field, value, match", [("width", 8000, "widths <= 1024"), ("blocks", 100000, "blocks <= 16"),
                                                 ("dim", 3000, "dim must be in 2..8"),
                                                 ("n_width", 1000, "weights .* at most 500,000"),
                                                 ("width", 2.5, "width must be a whole number")])
def test_a_model_file_with_huge_sizes_is_refused_before_building(tiny, tmp_path, field, value, match):
    def enlarge(d):
        d["config"][field] = value
        d["certificate"] = None  # no digest to catch the change first: the bounds must

    bad = _edited(tiny, tmp_path / "huge.pt", enlarge)
    with pytest.raises(UserError, match=match):
        load_model(bad)


@pytest.mark.parametrize("setting, match", [("model.blocks=100000", "blocks <= 16"), ("model.width=8000", "widths"),
                                            ("train.batch_size=10000000", "batch_size 10000000"),
                                            ("train.open_extent=1e200", "open_extent 1e[+]200"),
                                            ("train.iterations=1000000000", "at most 200000"),
                                            ("model.dim=3", "model.dim=3: the demonstrations are 2-D")])
def test_set_out_of_bounds_is_refused_before_training(skill, tmp_path, capsys, setting, match):
    assert main(["learn", str(skill), "-o", str(tmp_path / "m.pt"), "--set", setting, "--quiet"]) == 2
    err = _one_line(capsys)
    assert __import__("re").search(match, err), err
    assert not (tmp_path / "m.pt").exists() and "training" not in capsys.readouterr().out


# ----- learn never replaces unasked ---------------------------------------------------------------
def test_an_existing_sidecar_is_refused_like_the_model(skill, tmp_path, capsys):
    figure = tmp_path / "diagram.png"
    figure.write_bytes(b"the user's own diagram")
    assert main(["learn", str(skill), "-o", str(tmp_path / "diagram.pt"), *TINY]) == 2
    assert "diagram.png: exists (the figure beside" in _one_line(capsys)
    assert figure.read_bytes() == b"the user's own diagram" and not (tmp_path / "diagram.pt").exists()


def test_a_sidecar_path_that_is_a_folder_is_refused_before_training(skill, tmp_path, capsys):
    (tmp_path / "y.train.csv").mkdir()
    assert main(["learn", str(skill), "-o", str(tmp_path / "y.pt"), "--force", *TINY]) == 2
    assert "y.train.csv: is a folder" in _one_line(capsys)
    assert "training" not in capsys.readouterr().out


def test_force_replaces_the_set_all_or_nothing(skill, tiny, tmp_path, capsys):
    """An immutable old figure cannot be replaced: the old model, log and figure all stay."""
    model = tmp_path / "y.pt"
    model.write_bytes(tiny.read_bytes())
    log, figure = tmp_path / "y.train.csv", tmp_path / "y.png"
    log.write_text("old log\n")
    figure.write_bytes(b"old figure")
    if subprocess.run(["chattr", "+i", str(figure)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available on this file system")
    try:
        assert main(["learn", str(skill), "-o", str(model), "--force", "--figure", *TINY]) == 2
        assert "y.png: cannot be replaced" in _one_line(capsys)
    finally:
        subprocess.run(["chattr", "-i", str(figure)], check=True)
    assert model.read_bytes() == tiny.read_bytes() and log.read_text() == "old log\n"
    assert figure.read_bytes() == b"old figure"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".") and not p.name.endswith(".lock")) == []


def test_two_learns_of_one_model_at_once_one_wins(skill, tmp_path):
    out = tmp_path / "same.pt"
    args = ["learn", skill, "-o", out, *TINY]
    procs = [cli(tmp_path, *args, "--seed", str(seed)) for seed in (1, 2)]
    results = [(p.communicate(timeout=300), p.returncode) for p in procs]
    assert sorted(code for _, code in results) == [0, 2], results
    (loser_err,) = [err.strip() for (_, err), code in results if code == 2]
    assert loser_err.startswith("error: ") and "same.pt" in loser_err and "\n" not in loser_err
    assert "another learn" in loser_err or "exists" in loser_err
    (winner,) = [seed for seed, (_, code) in zip((1, 2), results) if code == 0]
    assert load_model(out).provenance["seed"] == winner


def test_two_calibrates_of_one_file_at_once_one_wins(tmp_path):
    """Two boards (yaw 0 and 5 degrees) calibrated into one file at once: one run writes it, the other
    refuses in one line; the file holds the winner's board (the normal it printed)."""
    import json
    import re

    import numpy as np

    out = tmp_path / "same.json"
    procs = [cli(tmp_path, "calibrate", "-o", out, "--points", "3", "--quiet", "--board-yaw-deg", str(yaw))
             for yaw in (0.0, 5.0)]
    results = [(p.communicate(timeout=600), p.returncode) for p in procs]
    assert sorted(code for _, code in results) == [0, 2], results
    (loser_err,) = [err.strip() for (_, err), code in results if code == 2]
    assert loser_err.startswith("error: ") and "same.json" in loser_err and "\n" not in loser_err
    assert "another calibrate" in loser_err or "exists" in loser_err
    (winner_out,) = [o for (o, _), code in results if code == 0]
    printed = json.loads(re.search(r"normal (\[[^\]]*\])", winner_out).group(1))
    from robot_app.io.calibration import load_calibration

    np.testing.assert_allclose(np.round(load_calibration(out).board.normal_world, 4), printed)
