"""`python -m robot_app learn` end to end on a small demo folder, and its one-line errors."""

import numpy as np
import torch

from robot_app.cli import main
from robot_app.ds import load_model
from robot_app.io.demos import SCHEMA, SCHEMA_VERSION, DemoWriter
from strokes import synthetic_stroke

RATE_HZ = 100.0
TINY = ["--set", "model.width=16", "--set", "model.n_width=32", "--set", "train.lr=1e-2", "--set", "train.energy_lr=1e-2",
        "--set", "train.warmup_iterations=200", "--iterations", "300", "--quiet"]


def write_skill(folder, n_demos=2):
    """A demo folder in the recorder's format from synthetic strokes in board metres."""
    meta = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "sample_rate_hz": RATE_HZ}
    writer = DemoWriter(folder, meta)
    for tr in synthetic_stroke(n_demos=n_demos, k=200, duration_s=2.0, goal=(0.05, -0.02), size=0.15):
        k = len(tr.t_s)
        writer.write_episode({
            "t_s": np.arange(k) / RATE_HZ, "q_rad": np.zeros((k, 7)), "dq_rad_s": np.zeros((k, 7)),
            "tip_world_m": np.zeros((k, 3)), "p_board_m": tr.x, "v_board_m_s": tr.x_dot * (tr.t_s[-1] / 1.99),
        }, {"source": "synthetic"})
    return folder


def test_learn_from_demo_folder_writes_model_log_and_figure(tmp_path, capsys):
    skill = write_skill(tmp_path / "demos" / "stroke")
    out = tmp_path / "models" / "stroke.pt"
    assert main(["learn", str(skill), "-o", str(out), "--figure", *TINY]) == 0
    printed = capsys.readouterr().out
    assert "certificate:" in printed and "random starts" in printed
    model = load_model(out)
    assert model.units == "m" and model.dim == 2
    assert model.certificate is not None and "converged_fraction" in model.certificate
    assert model.provenance["source"] == str(skill)
    raw = torch.load(out, weights_only=True)
    assert raw["training"]["demos"] == 2
    log = (tmp_path / "models" / "stroke.train.csv").read_text().splitlines()
    assert log[0] == "phase,iteration,train_loss,val_loss,lr,seconds" and len(log) > 2
    assert {row.split(",")[0] for row in log[1:]} == {"energy", "dynamics"}
    assert (tmp_path / "models" / "stroke.png").stat().st_size > 10_000
    # Single-demo training.
    one = tmp_path / "models" / "one.pt"
    assert main(["learn", str(skill), "--demos", "0", "-o", str(one), *TINY]) == 0
    assert load_model(one).training["demos"] == 1


def run_error(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    return err


def test_learn_errors_are_one_line_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "m.pt"
    assert "unknown LASA shape 'Gshape'" in run_error(capsys, ["learn", "--lasa", "Gshape", "-o", str(out)])
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "meta.json" in run_error(capsys, ["learn", str(empty), "-o", str(out)])
    assert "not found" in run_error(capsys, ["learn", str(tmp_path / "nope"), "-o", str(out)])
    assert "either a demo folder or --lasa" in run_error(capsys, ["learn", "-o", str(out)])
    assert "model.beta" in run_error(capsys, ["learn", "--lasa", "GShape", "-o", str(out), "--set", "beta=1"])
    skill = write_skill(tmp_path / "skill", n_demos=1)
    assert "has complete demos 0, not 3" in run_error(capsys, ["learn", str(skill), "--demos", "3", "-o", str(out)])
    assert not out.exists()
    out.write_bytes(b"precious")
    assert "--force" in run_error(capsys, ["learn", "--lasa", "GShape", "-o", str(out)])
    assert out.read_bytes() == b"precious"


def test_demo_file_with_nan_is_reported_with_its_name(tmp_path, capsys):
    skill = write_skill(tmp_path / "skill", n_demos=1)
    bad = skill / "demo_000.npz"
    with np.load(bad) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["p_board_m"][5, 0] = np.nan
    np.savez(bad, **arrays)
    err = run_error(capsys, ["learn", str(skill), "-o", str(tmp_path / "m.pt")])
    assert "demo_000.npz" in err and "NaN" in err


def test_iterations_help_says_what_it_changes_and_a_run_does_that(tmp_path, capsys):
    import pytest

    with pytest.raises(SystemExit):
        main(["learn", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "velocity-fit iterations" in help_text and "warm-up keeps train.warmup_iterations" in help_text
    skill = write_skill(tmp_path / "demos" / "stroke")
    argv = [a for a in TINY if a not in ("--iterations", "300")]
    assert main(["learn", str(skill), "-o", str(tmp_path / "m.pt"), *argv, "--iterations", "25"]) == 0
    assert "energy 200 it, dynamics 25 it" in capsys.readouterr().out
