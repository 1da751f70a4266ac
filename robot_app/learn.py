"""`learn` mode: demonstrations -> trained, certified model file + training log + figure."""

import datetime
import math
import os
import time
from pathlib import Path

import torch

from robot_app import __version__
from robot_app.ds import methods
from robot_app.ds.rollout import reproduce
from robot_app.ds.stability import certify, format_certificate
from robot_app.errors import UserError, file_error


def parse_indices(text):
    """'0,2,5' -> [0, 2, 5]; None -> None."""
    if text is None:
        return None
    try:
        return [int(s) for s in str(text).split(",") if s.strip() != ""]
    except ValueError:
        raise UserError(f"--demos expects comma-separated integers, got '{text}'")


def load_demonstrations(source_folder=None, lasa_shape=None, demos=None):
    """Trajectories, units and a provenance dict from a demo folder or a LASA shape."""
    if (source_folder is None) == (lasa_shape is None):
        raise UserError("give either a demo folder or --lasa SHAPE")
    if lasa_shape is not None:
        from robot_app.ds.lasa import UNITS, load_shape
        trajectories = load_shape(lasa_shape, demos)
        return trajectories, UNITS, {"source": f"lasa:{lasa_shape}", "demos": demos}
    from robot_app.io.demos import load_trajectories
    trajectories, meta = load_trajectories(source_folder)
    if demos is not None:
        bad = [i for i in demos if not 0 <= i < len(trajectories)]
        if bad:
            raise file_error(source_folder, f"has demos 0..{len(trajectories) - 1}, not {bad}")
        trajectories = [trajectories[i] for i in demos]
    return trajectories, "m", {"source": str(source_folder), "demos": demos, "skill_meta": meta}


def output_paths(model_path: Path) -> dict:
    stem = model_path.with_suffix("")
    return {"model": model_path, "log": Path(f"{stem}.train.csv"), "figure": Path(f"{stem}.png")}


def learn(out, source_folder=None, lasa_shape=None, demos=None, preset_name="tuned", seed=0,
          iterations=None, overrides=(), force=False, figure=True, progress=True, print_fn=print):
    """Train, certify and save a model; returns it.

    Nothing is written if the data are bad; an existing model file is kept unless `force`.
    """
    import_s = seconds_since_process_start()
    out = Path(out)
    paths = output_paths(out)
    if out.exists() and not force:
        raise file_error(out, "exists; pass --force to overwrite it")
    methods.check_method(preset_name, overrides)
    trajectories, units, provenance = load_demonstrations(source_folder, lasa_shape, demos)
    torch.set_num_threads(1)
    provenance.update({"preset": preset_name, "overrides": list(overrides), "seed": seed, "robot_app": __version__,
                       "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")})
    print_fn(f"training '{preset_name}' on {len(trajectories)} demo(s) from {provenance['source']}")
    if iterations is not None:
        overrides = [*overrides, f"train.iterations={iterations}"]
    model = methods.fit(preset_name, trajectories, units, seed=seed, overrides=overrides, log_path=paths["log"],
                        progress=progress, provenance=provenance)
    print_fn(training_line(model, units))
    model.certificate = certify(model, trajectories, seed=seed)
    print_fn(format_certificate(model.certificate))
    split = {"import": import_s, **{k: p["seconds"] for k, p in model.training.get("phases", {}).items()},
             "certificate": model.certificate["seconds"]}
    model.training["time_split_s"] = split
    model.save(out)
    split["model file"] = seconds_since_process_start()
    print_fn(f"wrote {out}" + (f" and {paths['log']}" if paths["log"].exists() else ""))
    if figure and model.dim == 2:
        from robot_app.ds.plots import save_model_figure
        t0 = time.perf_counter()
        save_model_figure(paths["figure"], model, trajectories, reproduce(model, trajectories),
                          f"{provenance['source']} ({preset_name})")
        split["figure"] = time.perf_counter() - t0
        print_fn(f"wrote {paths['figure']}")
    print_fn("time (wall s): " + ", ".join(f"{k} {v:.1f}" for k, v in split.items()) + " (model file: since process start)")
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
    """One line on how training went, for any method."""
    t = model.training
    seconds = t.get("seconds", t.get("train_s", float("nan")))
    line = f"trained in {seconds:.1f} s"
    if "phases" in t:
        line += ", " + ", ".join(f"{k} {p['iterations']} it" for k, p in t["phases"].items())
    if "val_rms_velocity" in t:
        line += f"; validation RMS velocity error {t['val_rms_velocity']:.3g} {units}/s"
    return line


def main_learn(args):
    learn(args.out, source_folder=args.demo_folder, lasa_shape=args.lasa, demos=parse_indices(args.demos),
          preset_name=args.preset, seed=args.seed, iterations=args.iterations, overrides=args.set, force=args.force,
          figure=not args.no_figure, progress=not args.quiet)
