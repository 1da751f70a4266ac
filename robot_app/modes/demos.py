"""The `demos` mode: list a skill's demos, or delete some of them by index.

``python -m robot_app demos GShape`` lists ``demos/GShape/``; ``--delete 1,3`` removes
``demo_001.npz`` and ``demo_003.npz`` (all or nothing, see `robot_app.io.demos.delete_demos`).
"""

import re
import sys
from pathlib import Path

from robot_app.errors import UserError, file_error
from robot_app.io import demos as demoio

INDEX_TOKEN = re.compile(r"^\s*\d+\s*$")  # one index of --delete: a whole number, no sign


def skill_folder(skill: str, demos_root) -> Path:
    """A plain name is ``demos_root/name``; anything with a path separator is the folder itself."""
    if not skill or skill in (".", ".."):
        raise UserError(f"demos {skill!r}: expected a skill name (e.g. GShape) or a folder path (demos/GShape)")
    return Path(skill) if ("/" in skill or "\\" in skill) else Path(demos_root) / skill


def parse_delete(text: str, folder) -> list:
    """``"1,3"`` -> ``[1, 3]``; anything else (empty, ``-1``, ``1,,2``, ``x``) is one error naming `folder`."""
    tokens = str(text).split(",")
    bad = [t for t in tokens if not INDEX_TOKEN.match(t)]
    if bad:
        raise file_error(folder, f"--delete {text!r}: {bad[0].strip()!r} is not a demo index (expected N[,M...], "
                                 f"whole numbers >= 0 as in demo_NNN.npz); nothing deleted")
    return [int(t) for t in tokens]


def listing_text(folder, rows, meta) -> str:
    """The table `demos SKILL` prints."""
    partial = sum(r["partial"] for r in rows)
    deleted = len(meta.get("deleted_episodes", []))
    head = (f"{folder}: skill {meta.get('skill', '?')}, {len(rows)} demo(s)"
            + (f" ({partial} partial)" if partial else "") + f" at {meta['sample_rate_hz']:g} Hz"
            + (f", {deleted} deleted" if deleted else "")
            + f"; the next recording becomes demo_{demoio.next_demo_index(folder, meta):03d}.npz")
    lines = [head, f"{'index':>5}  {'file':<22} {'kind':<9} {'partial':<7} {'samples':>7} {'dur_s':>6} "
                   f"{'length_mm':>9} {'peak_mm_s':>9}  source"]
    for r in rows:
        if r["problem"] is not None:
            lines.append(f"{r['index']:>5}  {r['file']:<22} {r['kind']:<9} {'yes' if r['partial'] else 'no':<7} "
                         f"unreadable: {r['problem']}")
            continue
        lines.append(f"{r['index']:>5}  {r['file']:<22} {r['kind']:<9} {'yes' if r['partial'] else 'no':<7} "
                     f"{r['samples']:>7} {r['duration_s']:>6.2f} {r['path_length_m'] * 1e3:>9.1f} "
                     f"{r['peak_speed_m_s'] * 1e3:>9.1f}  {r['source']}")
    if not rows:
        lines.append("  (no demos)")
    return "\n".join(lines)


def run_demos(skill: str, demos_root="demos", delete: str = None) -> str:
    """List the demos of `skill`, or delete `delete` (``"N[,M...]"``) from it; returns the text to print."""
    folder = skill_folder(skill, demos_root)
    if delete is None:
        rows = demoio.list_demos(folder)
        return listing_text(folder, rows, demoio.read_meta(folder))
    if not folder.is_dir():
        raise file_error(folder, "demo folder not found; nothing deleted")
    gone = demoio.delete_demos(folder, parse_delete(delete, folder), on_wait=lambda: print(
        f"{folder}: a recording (or another delete) is writing it; waiting for it to finish", file=sys.stderr,
        flush=True))
    left = [r["index"] for r in demoio.list_demos(folder)]
    meta = demoio.read_meta(folder)
    return (f"deleted {', '.join(f.name for f in gone)} from {folder}/; "
            f"left: {', '.join(map(str, left)) if left else 'none (an empty skill)'}; "
            f"the next recording becomes demo_{demoio.next_demo_index(folder, meta):03d}.npz")
