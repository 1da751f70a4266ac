"""`learn` mode: demonstrations -> trained, certified model file + training log + figure."""

import datetime
import math
import os
import time
from pathlib import Path

import numpy as np

from robot_app import __version__
from robot_app.ds import methods
from robot_app.ds.rollout import reproduce
from robot_app.ds.stability import certify, format_certificate
from robot_app.errors import UserError, file_error
from robot_app.io.atomic import StagedFiles, recover_staged
from robot_app.io.lock import folder_lock
from robot_app.io.recovery import note
from robot_app.io.paths import check_distinct, check_output_file

MIN_DEMO_SAMPLES = 10  # a demonstration needs at least this many samples ...
MIN_DEMO_EXCURSION_M = 5e-3  # ... and its pen must get at least this far from its first point, m


def parse_indices(text):
    """'0,2,5' -> [0, 2, 5]; None -> None."""
    if text is None:
        return None
    try:
        indices = [int(s) for s in str(text).split(",") if s.strip() != ""]
    except ValueError:
        raise UserError(f"--demos expects comma-separated integers, got '{text}'")
    repeated = sorted({i for i in indices if indices.count(i) > 1})
    if repeated:  # a repeated demo would weigh twice in the fit and appear twice in the benchmark's means
        raise UserError(f"--demos {text}: demo {', '.join(map(str, repeated))} given more than once")
    return indices


def load_demonstrations(source_folder=None, lasa_shape=None, demos=None):
    """Trajectories, units, a provenance dict and a name per trajectory, from a demo folder or a LASA shape."""
    if (source_folder is None) == (lasa_shape is None):
        raise UserError("give either a demo folder or --lasa SHAPE")
    if lasa_shape is not None:
        from robot_app.ds.lasa import UNITS, load_shape
        trajectories = load_shape(lasa_shape, demos)
        names = [f"lasa:{lasa_shape} demo {i}" for i in (demos if demos is not None else range(len(trajectories)))]
        return trajectories, UNITS, {"source": f"lasa:{lasa_shape}", "demos": demos}, names
    from robot_app.io.demos import load_demo_set
    trajectories, meta, files = load_demo_set(source_folder, demos)  # demos: the NNN of demo_NNN.npz
    return trajectories, "m", {"source": str(source_folder), "demos": demos, "skill_meta": meta,
                               "demo_files": [f.name for f in files]}, [str(f) for f in files]


def check_demos_move(trajectories, units: str, names, min_samples: int = MIN_DEMO_SAMPLES) -> None:
    """Refuse a demonstration too short, or whose pen never leaves its start by `MIN_DEMO_EXCURSION_M`."""
    from robot_app.ds.stability import METRES_PER_UNIT

    per_unit = METRES_PER_UNIT.get(units, 1.0)
    for tr, name in zip(trajectories, names):
        if len(tr.t_s) < min_samples:
            raise UserError(f"{name}: has {len(tr.t_s)} samples, need at least {min_samples} to learn from it")
        excursion_m = float(np.linalg.norm(tr.x - tr.x[0], axis=1).max()) * per_unit
        if excursion_m < MIN_DEMO_EXCURSION_M:
            raise UserError(f"{name}: the pen moves only {excursion_m * 1e3:.2f} mm from its start "
                            f"(need >= {MIN_DEMO_EXCURSION_M * 1e3:g} mm); record it again or leave it out (--demos)")


def output_paths(model_path: Path) -> dict:
    """The files `learn` writes: the model first (the main file), then its sidecars."""
    stem = model_path.with_suffix("")
    return {"model": model_path, "log": Path(f"{stem}.train.csv"), "figure": Path(f"{stem}.png")}


def check_request(out, force: bool, seed: int, iterations, overrides) -> dict:
    """Everything about the arguments that can be checked before any data is read; the output paths."""
    out = check_output_file(out, (".pt",), "-o")
    paths = output_paths(out)
    check_distinct(paths)
    check_free(paths, force)
    if seed < 0:
        raise UserError(f"--seed {seed}: must be >= 0")
    if iterations is not None and iterations < 1:
        raise UserError(f"--iterations {iterations}: must be >= 1")
    check_overrides_finite(overrides)
    return paths


def check_free(paths: dict, force: bool) -> None:
    """Each file `learn` writes is a plain file or absent; without `force`, absent (the model's
    sidecars, ``<model>.png`` and ``<model>.train.csv``, count as the model: never replaced unasked)."""
    model = paths["model"]
    for role, p in paths.items():
        if p.is_dir() or (p.exists() and not p.is_file()):
            raise file_error(p, f"is {'a folder' if p.is_dir() else 'not a regular file'}; the {role} of "
                                f"{model} cannot be written there")
        if p.exists() and not force:
            whose = "" if p == model else f" (the {role} beside {model})"
            raise file_error(p, f"exists{whose}; pass --force to overwrite it")


def check_overrides_finite(overrides) -> None:
    """Refuse ``--set section.field=nan`` (or inf): every numeric setting must be finite."""
    for text in overrides:
        value = text.partition("=")[2].strip()
        try:
            finite = math.isfinite(float(value))
        except ValueError:
            continue  # not a number: the preset's own parser reports it
        if not finite:
            raise UserError(f"--set {text}: must be a finite number")


def check_dim_override(overrides, dim: int, trajectories) -> None:
    """Refuse ``--set model.dim=D`` that differs from the demonstrations' dimension (the model takes the data's)."""
    if any(text.partition("=")[0].strip() == "model.dim" for text in overrides):
        data_dim = trajectories[0].x.shape[1]
        if dim != data_dim:
            raise UserError(f"--set model.dim={dim}: the demonstrations are {data_dim}-D, and the model's dimension "
                            "is the data's; leave model.dim out")


def learn(out, source_folder=None, lasa_shape=None, demos=None, preset_name="tuned", seed=0,
          iterations=None, overrides=(), force=False, figure=False, progress=True, print_fn=print, on_progress=None,
          on_trained=None):
    """Train, certify and save a model; returns it.

    Every argument and output path is checked, and the data read and checked, before training.
    The model, its training log and its figure are written under temporary names and moved
    into place together at the end: an interrupted or failed run leaves the old files (and
    no sidecar of a model that does not exist); an existing model is kept unless `force`.
    `on_progress` receives the training-log rows as training makes them (`methods.fit`);
    `on_trained` the trained model before it is certified (to show it meanwhile).
    """
    out = Path(out)
    paths = check_request(out, force, seed, iterations, overrides)
    methods.check_method(preset_name, overrides)
    if iterations is not None and methods.canonical(preset_name) in methods.BASELINES:
        raise UserError(f"--iterations applies to the Lyapunov presets, not to '{methods.canonical(preset_name)}'")
    trajectories, units, provenance, names = load_demonstrations(source_folder, lasa_shape, demos)
    stride = 1
    if methods.canonical(preset_name) not in methods.BASELINES:
        from robot_app.ds.config import get_preset
        preset = get_preset(methods.canonical(preset_name), overrides)
        stride = preset.train.stride
        check_dim_override(overrides, preset.model.dim, trajectories)
    check_demos_move(trajectories, units, names, max(MIN_DEMO_SAMPLES, stride + 1))
    import torch  # here, not at the top: argument and path errors come before this slow import

    torch.set_num_threads(1)
    provenance.update({"preset": preset_name, "overrides": list(overrides), "seed": seed, "robot_app": __version__,
                       "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")})
    print_fn(f"training '{preset_name}' on {len(trajectories)} demo(s) from {provenance['source']}")
    if iterations is not None:
        overrides = [*overrides, f"train.iterations={iterations}"]
    startup_s = seconds_since_process_start()  # interpreter, imports (torch) and data
    with folder_lock(out, wait=False, what="another learn or certify"), StagedFiles(paths, replace=force) as staged:
        note([line for p in paths.values() for line in recover_staged(p)])
        check_free(paths, force)  # again under the lock: another learn may have finished meanwhile
        # Certified where it was fitted (each side-by-side candidate in its own process), unless
        # `on_trained` is to show the field before its certificate.
        check = None if on_trained is not None else (lambda m: certify(m, trajectories, seed=seed))
        model = methods.fit(preset_name, trajectories, units, seed=seed, overrides=overrides, log_path=staged["log"],
                            progress=progress, provenance=provenance, on_progress=on_progress, check=check)
        print_fn(training_line(model, units))
        if on_trained is not None:
            on_trained(model)
            model.certificate = certify(model, trajectories, seed=seed)
        print_fn(format_certificate(model.certificate))
        split = {"startup": startup_s, **{k: p["seconds"] for k, p in model.training.get("phases", {}).items()},
                 "certificate": model.certificate["seconds"]}
        model.training["time_split_s"] = split
        model.save(staged["model"])
        if figure and model.dim == 2:
            from robot_app.ds.plots import save_model_figure
            t0 = time.perf_counter()
            save_model_figure(staged["figure"], model, trajectories, reproduce(model, trajectories),
                              f"{provenance['source']} ({preset_name})")
            split["figure"] = time.perf_counter() - t0
    split["files in place"] = seconds_since_process_start()
    written = [p for p in paths.values() if p.exists()]
    print_fn(f"wrote {', '.join(map(str, written))}")
    print_fn("time (wall s): " + ", ".join(f"{k} {v:.1f}" for k, v in split.items())
             + " (startup and files in place: since process start)")
    return model


def seconds_since_process_start() -> float:
    """Wall seconds since this process started (from Linux's /proc; NaN elsewhere)."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        uptime_s = float(Path("/proc/uptime").read_text().split()[0])
        return uptime_s - int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


def training_line(model, units: str) -> str:
    """How training went, for any method (one line; a second names the side-by-side candidates)."""
    t = model.training
    seconds = t.get("seconds", t.get("train_s", float("nan")))
    line = f"trained in {seconds:.1f} s"
    if "phases" in t:
        line += ", " + ", ".join(f"{k} {p['iterations']} it" for k, p in t["phases"].items())
    if "val_rms_velocity" in t:
        line += f"; validation RMS velocity error {t['val_rms_velocity']:.3g} {units}/s"
    if "candidates" in t:
        from robot_app.ds.candidates import SCORE_STRIDE

        scores = ", ".join(f"{c['reproduction_dtw']:.0f}{' (kept)' if c['kept'] else ''}" for c in t["candidates"])
        line += (f"\nkept the best of {len(t['candidates'])} fits side by side; their reproductions' DTW distance "
                 f"to the demos (every {SCORE_STRIDE}th sample): {scores} {units}")
    return line


def main_learn(args):
    learn(args.out, source_folder=args.demo_folder, lasa_shape=args.lasa, demos=parse_indices(args.demos),
          preset_name=args.preset, seed=args.seed, iterations=args.iterations, overrides=args.set, force=args.force,
          figure=args.figure, progress=not args.quiet)
