"""Output paths checked when the arguments are read, before any training, recording or simulation.

A path is accepted if its nearest existing ancestor is a folder in which a file can really be
created (probed with a temporary file: as root, `os.access` says yes even for ``/proc``), no
component on the way is a file, the name has the expected extension, and the files one
command writes are distinct.
"""

import os
import tempfile
from pathlib import Path

from robot_app.errors import UserError

# Longest name of one path component that a command creates, bytes: the file system allows 255 and the
# temporary names beside it add up to about 30 (``.NAME.XXXXXXXX.PID.replaced``, ``.NAME.new-PID``).
MAX_NAME_BYTES = 200
MAX_PATH_BYTES = 4000  # longest whole path (PATH_MAX is 4096)


def check_name_length(name, label: str, target=None) -> None:
    """Refuse a file or folder name too long to create with its temporaries (ENAMETOOLONG), before any work."""
    size = len(os.fsencode(str(name)))
    if size > MAX_NAME_BYTES:
        shown = str(target if target is not None else name)
        raise UserError(f"{label} {shown[:60]}...: the name {str(name)[:20]}... is {size} bytes long, at most "
                        f"{MAX_NAME_BYTES}")


def _check_lengths(path: Path, label: str, target) -> None:
    full = os.path.abspath(path)
    if len(os.fsencode(full)) > MAX_PATH_BYTES:
        raise UserError(f"{label} {str(target)[:60]}...: the path is {len(os.fsencode(full))} bytes long, at most "
                        f"{MAX_PATH_BYTES}")
    for part in Path(full).parts:
        check_name_length(part, label, target)


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe_writable(folder: Path, label: str, target: Path) -> None:
    try:
        fd, tmp = tempfile.mkstemp(prefix=".write-test-", dir=folder)
    except OSError as e:
        raise UserError(f"{label} {target}: cannot create files in {folder} ({e.strerror or type(e).__name__})") \
            from None
    os.close(fd)
    os.unlink(tmp)


def check_output_dir(path, label: str, target=None) -> Path:
    """A folder that can be created (with its parents) or exists and is writable.

    `target` is the path the user gave, named in the message (default: `path`).
    """
    path = Path(path)
    target = path if target is None else target
    _check_lengths(path, label, target)
    base = _nearest_existing(path)
    if not base.is_dir():
        what = "is a file" if base == Path(target) else f"goes through {base}, which is a file, not a folder"
        raise UserError(f"{label} {target}: {what}")
    _probe_writable(base, label, target)
    return path


def check_output_file(path, suffixes, label: str) -> Path:
    """A file name with one of `suffixes` (e.g. ``(".pt",)``) whose folder is writable (or creatable)."""
    path = Path(path)
    _check_lengths(path, label, path)
    if path.is_dir():
        raise UserError(f"{label} {path}: is a folder, expected a file name")
    if suffixes and path.suffix.lower() not in suffixes:
        raise UserError(f"{label} {path}: expected a {' or '.join(suffixes)} file name")
    check_output_dir(path.parent, label, target=path)
    return path


def check_distinct(paths: dict) -> None:
    """The files one command writes ({role: path}) must all differ."""
    seen = {}
    for role, p in paths.items():
        key = os.path.normcase(os.path.abspath(p))
        if key in seen:
            raise UserError(f"{p}: would be written as both the {seen[key]} and the {role}")
        seen[key] = role


def _real(p) -> str:
    return os.path.normcase(os.path.realpath(p))


def check_apart(path, label: str, folders=(), files=()) -> None:
    """Refuse an output `path` inside a folder the command writes (`folders`) or equal to a file it reads
    (`files`: paths or other arguments, e.g. ``lasa:GShape``, which then match nothing; None ignored):
    ``record --trace demos/SKILL/meta.json`` must not replace the skill's meta."""
    real = _real(path)
    for folder in folders:
        if os.path.commonpath([real, _real(folder)]) == _real(folder):
            raise UserError(f"{label} {path}: is inside {folder}, which this command writes; choose a path outside it")
    for f in files:
        if f is not None and real == _real(f):
            raise UserError(f"{label} {path}: is {f}, which this command reads; choose another file")
