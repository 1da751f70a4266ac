"""Write ``runs/<name>/report.html`` (+ ``report/*.png``) from a run folder, and ``runs/index.html``.

``write_report(folder)`` reads only the folder's ``summary.json`` and ``log.npz`` and, for the
field's streamlines, V and the demonstrations, the model file named in the summary (or a
model object passed in). It is what `execute` calls after a run and what
``python -m robot_app report runs/<name>`` reruns.
"""

import json
import os
import time
from pathlib import Path

import numpy as np

from robot_app.errors import file_error, reading
from robot_app.io.atomic import write_bytes_atomic
from robot_app.io.atomic import write_png_atomic
from robot_app.report import data, figures, page
from robot_app.sim_defaults import BOARD_SIZE_M

FIG_DIR = "report"  # figures go to runs/<name>/report/
DEVIATION_LIMIT_MM = 1.0  # a start whose path leaves its rollout by more than this is highlighted, mm
OFF_PLANE_LIMIT_MM = 0.5  # ... or that leaves the plane by more than this, mm
JOINT_MARGIN_MIN_RAD = 0.1  # ... or that comes closer than this to a joint limit (the planning margin), rad
RATIO_TOL = 1e-6  # a joint-speed ratio this far above the controller's cap still counts as at the cap
VIDEO_FPS_DEFAULT = 30  # frame rate of a run whose summary does not give its video's


def save_figure(path, fig) -> None:
    """A figure as PNG, cropped to its content."""
    write_png_atomic(path, fig, bbox_inches="tight", pad_inches=0.08)


# ----- inputs ----------------------------------------------------------------------------------
def load_run_model(summary: dict):
    """The run's model from the path in its summary, or (None, why not)."""
    from robot_app.ds import load_model
    from robot_app.errors import UserError

    path = Path(summary["model"]["path"])
    if not path.is_file():
        return None, f"model file {path} not found: no streamlines, level sets or V"
    try:
        return load_model(path), ""
    except UserError as e:
        return None, f"model not readable ({e}): no streamlines, level sets or V"


def placement_of(summary: dict, model):
    from robot_app.robot.field import Placement

    pl = summary["placement"]
    goal_model = model.goal if model is not None else summary["model"].get("goal_model", pl["goal_board_m"])
    return Placement(pl["scale_m_per_unit"], goal_model, pl["goal_board_m"])


def field_of(summary: dict, model, placement):
    from robot_app.robot.field import BoardField

    opts = summary.get("field_options", {})
    return BoardField(model, placement, opts.get("speed_scale", 1.0), opts.get("max_speed_m_s"))


# ----- the model: files, training curve, certificate -------------------------------------------
def _relative_link(target: Path, folder: Path) -> str | None:
    """`target` relative to the run folder (for an href), or None if it does not exist."""
    import os

    return os.path.relpath(target.resolve(), folder.resolve()) if target.is_file() else None


def train_log_path(summary: dict) -> Path:
    """The training log `learn` wrote beside the run's model (``<model>.train.csv``)."""
    from robot_app.modes.learn import output_paths

    return output_paths(Path(summary["model"]["path"]))["log"]


def model_files(summary: dict, folder: Path) -> list:
    """(label, href or None, shown path) of the run's files and its model's: summary, log, model, training log."""
    model, train_log = Path(summary["model"]["path"]), train_log_path(summary)
    return [("run summary", "summary.json", "summary.json"), ("run log (per control tick)", "log.npz", "log.npz"),
            ("model", _relative_link(model, folder), str(model)),
            ("training log", _relative_link(train_log, folder), str(train_log))]


def certificate_text(summary: dict, model) -> str:
    """The stability certificate as `learn` prints it (from the model file), else the summary's copy."""
    from robot_app.ds.stability import format_certificate

    cert = getattr(model, "certificate", None)
    if isinstance(cert, dict):
        try:
            return format_certificate(cert)
        except (KeyError, TypeError, ValueError):
            pass
    short = summary["model"].get("certificate") or {}
    return "\n".join(f"{k}: {v}" for k, v in short.items()) or "no certificate"


def model_html(summary: dict, model, folder: Path, figdir: Path) -> str:
    """The model section: links to the run's and model's files, the training curve, the certificate."""
    files = model_files(summary, folder)
    items = "".join(f'<li>{page.esc(label)}: ' + (f'<a href="{page.esc(href)}"><code>{page.esc(shown)}</code></a>'
                                                   if href else f'<code>{page.esc(shown)}</code> (not found)') + "</li>"
                    for label, href, shown in files)
    from robot_app.errors import UserError

    try:
        curve = data.read_train_log(train_log_path(summary))
        save_figure(figdir / "training.png", figures.training_figure(curve))
        training = f'<figure><img src="{FIG_DIR}/training.png" alt="training and validation loss"></figure>'
    except UserError as e:
        training = f'<p class="note">No training curve: {page.esc(e)}</p>'
    return page.model_section(items, training, page.esc(certificate_text(summary, model)))


# ----- the report ------------------------------------------------------------------------------
def _fmt(x, spec: str) -> str:
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)


def start_rows(summary: dict, rises_per_start, colours) -> list:
    """Cells (html, css class) of the per-start table; failing values get class ``bad``."""
    cfg = summary["config"]
    cap = cfg.get("control", {}).get("joint_speed_fraction", 0.9)
    rows = []
    for s, rises, c in zip(summary["starts"], rises_per_start, colours):
        dev, off = s["max_deviation_from_rollout_mm"], s["max_off_plane_mm"]
        ratio, margin = s["peak_joint_speed_ratio"], s["min_joint_margin_rad"]
        swatch = f'<span class="sw" style="display:inline-block;width:9px;height:9px;border-radius:50%;background:{c}"></span> '
        rows.append([
            (f"{swatch}{s['index'] + 1}", ""), (page.esc(s["label"]), ""),
            (f"{s['start_board_m'][0]:+.3f}, {s['start_board_m'][1]:+.3f}", ""),
            ("yes" if s["converged"] else "no", "" if s["converged"] else "bad"),
            (_fmt(s["time_to_converge_s"], ".2f"), "" if s["converged"] else "bad"),
            (_fmt(s["final_error_mm"], ".3f"), "" if s["final_error_mm"] <= cfg["goal_tol_mm"] else "bad"),
            (_fmt(dev, ".3f"), "bad" if dev is not None and dev > DEVIATION_LIMIT_MM else ""),
            (_fmt(off, ".4f"), "bad" if off is not None and off > OFF_PLANE_LIMIT_MM else ""),
            (_fmt(ratio, ".2f"), "bad" if ratio is not None and ratio > cap + RATIO_TOL else ""),
            (_fmt(margin, ".3f"), "bad" if margin < JOINT_MARGIN_MIN_RAD else ""),
            ("–" if rises is None else str(len(rises)), "bad" if rises else ""),
        ])
    return rows


TABLE_HEADER = ["#", "label", "start u, v (m)", "converged", "t converge (s)", "final error (mm)",
                "max dev. from rollout (mm)", "max off-plane (mm)", "peak joint speed / limit", "min joint margin (rad)",
                "V rises"]


def energy_html(energies, summary) -> str:
    """What the report says about V: where it did not decrease outside pushes."""
    if energies is None:
        return '<p class="note">No V: the model has no energy function, or its file could not be read.</p>'
    findings = []
    for s, e in zip(summary["starts"], energies):
        for r in e["rises"]:
            findings.append(f"start {s['index'] + 1} ({page.esc(s['label'])}): V rose by {100 * r['rise_rel']:.2f} % "
                            f"between {r['t_from_s']:.3f} s and {r['t_to_s']:.3f} s")
    rule = (f"Checked on every logged field-phase sample outside pushes, farther than {data.V_MIN_DIST_M * 1e3:g} mm "
            f"from the goal; a rise below {100 * data.V_RISE_REL_TOL:g} % of V counts as numerical noise.")
    if not findings:
        verdict = (f'<p>{page.badge(True, "V decreased")} along every executed path outside pushes '
                   f'({len(energies)} start{"s" if len(energies) != 1 else ""}).</p>')
    else:
        n = sum(1 for e in energies if e["rises"])
        verdict = (f'<p>{page.badge(False, no="V rose")} on {n} of {len(energies)} start(s), outside pushes:</p>'
                   f'<ul class="findings">' + "".join(f"<li>{f}</li>" for f in findings) + "</ul>")
    return (verdict + f'<p class="note">{rule}</p>'
            f'<figure><img src="{FIG_DIR}/energy.png" alt="V along the executed paths"></figure>')


def meta_items(summary: dict) -> list:
    m, cal, run = summary["model"], summary["calibration"], summary.get("run", {})
    cert = m.get("certificate") or {}
    if "certificate" in m and m["certificate"] is None:
        cert_html = "none (the model has no stability certificate; run with --allow-uncertified)"
    elif "passed" in cert or "certificate_passed" in m:
        passed = cert.get("passed", m.get("certificate_passed")) is True  # "no" or 1 is not a pass
        parts = [page.badge(passed)]
        if "det_min" in cert:
            parts.append(f"det(∂y/∂x) in [{cert['det_min']:.3g}, {cert['det_max']:.3g}]")
        if "converged_fraction" in cert:
            parts.append(f"{100 * cert['converged_fraction']:.1f} % of {cert.get('starts', '?')} random starts converge")
        cert_html = " &middot; ".join(parts)
    else:
        cert_html = "none"
    versions = run.get("versions", {})
    pl = summary["placement"]
    items = [
        ("model", f"<code>{page.esc(m['path'])}</code>"),
        ("method / preset", page.esc(f"{m.get('method', '?')} / {m.get('preset') or '–'}")),
        ("trained on", page.esc(m.get("provenance_source") or "–")),
        ("certificate", cert_html),
        ("placement", page.esc(f"{pl['scale_m_per_unit']:g} board m per model {m.get('units', '?')}, goal at "
                               f"({pl['goal_board_m'][0]:+.3f}, {pl['goal_board_m'][1]:+.3f}) m")),
        ("calibration", f"<code>{page.esc(cal['path'])}</code> sha256 <code>{page.esc(str(cal.get('sha256', ''))[:16])}</code>"),
        ("command", f"<code>{page.esc(run.get('command', '–'))}</code>"),
        ("date (UTC)", page.esc(run.get("date_utc", "–"))),
        ("software", page.esc(", ".join(f"{k} {v}" for k, v in versions.items()) or "–")),
        ("result", f"{page.badge(summary['all_converged'], 'all converged', 'not all converged')} "
                   f"{sum(s['converged'] for s in summary['starts'])}/{len(summary['starts'])} starts; worst final error "
                   f"{summary['max_final_error_mm']:.3f} mm; max deviation from rollout "
                   f"{summary['max_deviation_from_rollout_mm']:.3f} mm; max off-plane {summary['max_off_plane_mm']:.4f} mm"),
        ("simulation", page.esc(f"{summary['simulated_s']:.1f} s simulated in {summary['control_loop_wall_s']:.1f} s wall"
                                + (f"; control step median {summary['control_step']['median_us']:.0f} µs"
                                   if summary.get("control_step") else ""))),
    ]
    if summary.get("skipped_starts"):
        items.append(("skipped", f"{len(summary['skipped_starts'])} start(s) failed the reach checks (listed below)"))
    return items


def _hex(c) -> str:
    return "#%02x%02x%02x" % tuple(int(round(255 * x)) for x in c[:3])


def write_report(folder, model=None, print_fn=None) -> Path:
    """Write ``report.html`` and its figures into a run folder; returns the page's path.

    Parameters
    ----------
    folder : path
        ``runs/<name>/`` with ``summary.json`` and ``log.npz``.
    model : object, optional
        The run's model (``velocity``, optional ``energy``); default: read from the summary's path.
    """
    from robot_app.robot.kinematics import PandaKinematics

    folder = Path(folder)
    run = data.load_run(folder)
    s = run.summary
    note = ""
    if model is None:
        model, note = load_run_model(s)
    placement = placement_of(s, model)
    board_size = tuple(s["calibration"].get("board_size_m", BOARD_SIZE_M))
    dq_max = PandaKinematics().dq_max_rad_s
    n = len(s["starts"])
    colours = figures.start_colours(n)
    series = [data.series(run.log, i, dq_max) for i in range(n)]
    demos_board = []
    if model is not None:
        from robot_app.board_model import model_demos

        demos_board = [placement.to_board(d) for d in model_demos(model)]
    energies = (data.energy_along(run, model, placement, dq_max)
                if model is not None and hasattr(model, "energy") else None)
    figdir = folder / FIG_DIR
    starts = np.array([st["start_board_m"] for st in s["starts"]], dtype=float).reshape(-1, 2)
    pushes = [data.push_segments(run.log, i) for i in range(n)]
    save_figure(figdir / "overview.png", figures.overview_figure(
        board_size, run.goal_board_m, [x["p_board_m"] for x in series], run.rollouts, starts,
        [st["converged"] for st in s["starts"]], pushes, demos_board))
    write_png_atomic(figdir / "thumb.png", figures.thumbnail_figure(
        board_size, run.goal_board_m, [x["p_board_m"] for x in series], starts, [st["converged"] for st in s["starts"]]))
    save_figure(figdir / "time.png", figures.time_figure(
        series, s["config"]["goal_tol_mm"] * 1e-3, s["config"].get("control", {}).get("joint_speed_fraction", 0.9)))
    fld = run.log["phase"] == data.FIELD
    us = {k: run.log[k][fld] * 1e6 for k in ("step_s", "field_s", "kinematics_s", "solve_s") if k in run.log}
    save_figure(figdir / "timing.png", figures.timing_figure(
        us.get("step_s", []), us.get("field_s", []), us.get("kinematics_s", []), us.get("solve_s", [])))
    if energies is not None:
        save_figure(figdir / "energy.png", figures.energy_figure(energies))
    grid_html = ""
    if "grid" in s:
        grid_html = _grid(s, model, placement, board_size, run.goal_board_m, starts, demos_board, figdir)
    video_html = ""
    labels = [(f"start {i + 1} · {st['label']} · {'converged' if st['converged'] else 'NOT converged'}",
               _hex(colours[i])) for i, st in enumerate(s["starts"])]
    per_start = [data.per_start_video_name(i) for i in range(n)]
    if (folder / "video.mp4").is_file():
        seek = data.video_seek_s(run.log, s.get("video", {}).get("fps", VIDEO_FPS_DEFAULT))
        video_html = page.video_section(["video.mp4"], [(seek[i], *labels[i]) for i in range(n)])
    elif n and all((folder / name).is_file() for name in per_start):
        video_html = page.video_section(per_start, [(0.0, *labels[i]) for i in range(n)])
    skipped = s.get("skipped_starts", [])
    skipped_html = ""
    if skipped:
        skipped_html = (f'<p class="note">{len(skipped)} start(s) skipped before moving:</p><ul class="findings">' +
                        "".join(f"<li>({k['start_board_m'][0]:+.3f}, {k['start_board_m'][1]:+.3f}) m: "
                                f"{page.esc(k['reason'])}</li>" for k in skipped[:50]) +
                        (f"<li>… and {len(skipped) - 50} more (summary.json)</li>" if len(skipped) > 50 else "") +
                        "</ul>")
    from robot_app import __version__

    title = f"{folder.name}: {Path(s['model']['path']).name}"
    html = page.REPORT.substitute(
        title=page.esc(title), style=page.STYLE, script=page.SEEK_SCRIPT, version=page.esc(__version__),
        control_hz=page.esc(f"{s['config'].get('control_hz', 1000):g} Hz"),
        subtitle=page.esc(f"{sum(st['converged'] for st in s['starts'])}/{n} starts converged · "
                          f"{s.get('run', {}).get('date_utc', '')}"),
        meta=page.meta_list(meta_items(s)), video=video_html, grid=grid_html,
        table_note=(f'<p class="note">{page.esc(note)}</p>' if note else "") +
        f'<p class="note">Highlighted: not converged, final error above {s["config"]["goal_tol_mm"]:g} mm, deviation from '
        f'the rollout above {DEVIATION_LIMIT_MM:g} mm, off the plane by more than {OFF_PLANE_LIMIT_MM:g} mm, a joint '
        f'faster than the controller\'s cap, closer than {JOINT_MARGIN_MIN_RAD:g} rad to a joint limit, V rising.</p>',
        table=page.table(TABLE_HEADER, start_rows(s, [None] * n if energies is None else [e["rises"] for e in energies],
                                                  [_hex(c) for c in colours])),
        skipped=skipped_html, energy=energy_html(energies, s), folder=page.esc(folder),
        model=model_html(s, model, folder, figdir))
    out = folder / "report.html"
    write_bytes_atomic(out, html.encode())
    if print_fn is not None:
        print_fn(f"wrote {out}")
    return out


def _grid(s, model, placement, board_size, goal, starts, demos_board, figdir) -> str:
    field = field_of(s, model, placement) if model is not None else None
    energy = None
    if model is not None and hasattr(model, "energy"):
        energy = lambda p: model.energy(placement.to_model(p))  # noqa: E731
    skipped = np.array([k["start_board_m"] for k in s.get("skipped_starts", [])], dtype=float).reshape(-1, 2)
    t = np.array([np.nan if st["time_to_converge_s"] is None else st["time_to_converge_s"] for st in s["starts"]])
    conv = np.array([st["converged"] for st in s["starts"]], dtype=bool)
    save_figure(figdir / "grid_map.png", figures.grid_map_figure(
        board_size, goal, None if field is None else field.velocity, energy, starts, t, conv, skipped, demos_board))
    g = s["grid"]
    note = (f"{g['n']} x {g['n']} starts over the board (cell centres): {int(conv.sum())} converged, "
            f"{int((~conv).sum())} did not, {len(skipped)} skipped by the reach checks. Each executed start is coloured "
            f"by its time to converge; grey lines: the field's streamlines; blue: level sets of V.")
    if len(t[conv]):
        note += f" Time to converge: median {np.median(t[conv]):.2f} s, max {np.max(t[conv]):.2f} s."
    return page.grid_section(page.esc(note))


# ----- the index -------------------------------------------------------------------------------
def _run_row(folder: Path):
    """(sort key, row html) of one run folder, or None if it has no readable summary.

    A summary of another shape (hand-edited, another version) is skipped like an unreadable
    one: the index is refreshed by every `execute`, which must not fail on another folder.
    """
    try:
        s = json.loads((folder / "summary.json").read_text())
        return _summary_row(folder, s, s["starts"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError):
        return None


def model_shape(model_entry: dict) -> str:
    """What the model draws, from its training data's source: a LASA shape or a demos folder's name."""
    src = str(model_entry.get("provenance_source") or "")
    return src.split(":", 1)[1] if src.startswith("lasa:") else (Path(src).name or "–")


def _summary_row(folder: Path, s: dict, starts: list):
    """(sort key, row html) of a run folder from its summary `s`."""
    mtime = (folder / "summary.json").stat().st_mtime
    date = str(s.get("run", {}).get("date_utc") or time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(mtime)))
    conv = sum(bool(st.get("converged")) for st in starts)
    ok = conv == len(starts)
    name = page.esc(folder.name)
    report = (folder / "report.html").is_file()
    link = f'<a href="{name}/report.html">{name}</a>' if report else name
    thumb = "–"
    if (folder / FIG_DIR / "thumb.png").is_file():  # without report.html (interrupted, deleted): no dead link
        thumb = f'<img class="thumb" src="{name}/{FIG_DIR}/thumb.png" alt="board overview of {name}">'
        thumb = f'<a href="{name}/report.html">{thumb}</a>' if report else thumb
    worst = s.get("max_final_error_mm")
    kind = f'{s["grid"]["n"]} x {s["grid"]["n"]} grid' if "grid" in s else f'{len(starts)} start{"s" * (len(starts) != 1)}'
    skipped = len(s.get("skipped_starts", []))
    kind += f", {skipped} skipped" if skipped else ""
    m = s.get("model", {})
    videos = sorted(f.name for f in folder.glob("video*.mp4"))
    video = (f'<a href="{name}/{page.esc(videos[0])}">{"video" if len(videos) == 1 else f"{len(videos)} videos"}</a>'
             if videos else "–")
    row = (f'<tr><td class="l"><strong>{link}</strong><br><span class="muted">{page.esc(kind)}</span></td>'
           f'<td class="l"><code>{page.esc(Path(m.get("path", "?")).name)}</code></td>'
           f'<td class="l">{page.esc(m.get("method") or "–")}</td><td class="l">{page.esc(model_shape(m))}</td>'
           f'<td class="l">{page.esc(date)}</td><td class="{"" if ok else "bad"}">{conv} / {len(starts)}</td>'
           f'<td>{_fmt(worst, ".3f")}</td><td class="l">{video}</td><td class="l">{thumb}</td></tr>')
    return (date, mtime), row


MARKER_BYTES = 4096  # the marker sits in the page's head, within its first bytes
OLD_INDEX_FOOTER = b"and by <code>python -m robot_app report --index"  # an index of a version before the marker


def check_our_index(path: Path) -> None:
    """Refuse to replace an ``index.html`` that this program did not write (no `page.INDEX_MARKER`)."""
    if not os.path.lexists(path):
        return
    if not path.is_file():
        raise file_error(path, "is not a regular file; the runs index is not written over it")
    with reading(path, "runs index"):
        with open(path, "rb") as f:
            head = f.read(MARKER_BYTES)
            tail = head + f.read()[-MARKER_BYTES:]
    if page.INDEX_MARKER.encode() not in head and OLD_INDEX_FOOTER not in tail:
        raise file_error(path, "was not written by robot_app (no index marker); kept it: move it away to let "
                               "the runs index be written there")


def write_index(runs_root, print_fn=None) -> Path:
    """Write ``runs_root/index.html``: one row per run folder with a summary, newest first.

    Hidden folders are not runs: an ``execute --force`` stages its run in ``.<name>.new-PID``
    until it is complete.
    """
    root = Path(runs_root)
    folders = [f for f in sorted(root.iterdir()) if f.is_dir() and not f.name.startswith(".")] if root.is_dir() else []
    rows = [r for r in (_run_row(f) for f in folders) if r is not None]
    rows.sort(key=lambda r: r[0], reverse=True)
    html = page.INDEX.substitute(style=page.STYLE, script=page.FILTER_SCRIPT, root=page.esc(root),
                                 count=f"{len(rows)} run{'s' * (len(rows) != 1)}", rows="\n".join(r for _, r in rows),
                                 marker=page.INDEX_MARKER)
    out = root / "index.html"
    check_our_index(out)
    write_bytes_atomic(out, html.encode())
    if print_fn is not None:
        print_fn(f"wrote {out}")
    return out
