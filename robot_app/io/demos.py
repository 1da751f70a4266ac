"""Demonstration folders ``demos/<skill>/``: ``demo_000.npz, demo_001.npz, ...`` + ``meta.json``.

Each ``.npz`` holds what the robot measured, sampled at the skill's fixed rate:

=================  ========  ===========================================================
array              shape     meaning
=================  ========  ===========================================================
``t_s``            (K,)      sample times from 0, s (exactly k / sample_rate_hz)
``q_rad``          (K, 7)    measured joint angles panda_joint1..7, rad
``dq_rad_s``       (K, 7)    measured joint velocities, rad/s
``tip_world_m``    (K, 3)    pen tip by forward kinematics of ``q_rad``, base frame, m
``p_board_m``      (K, 2)    pen tip in board coordinates (u, v), m
``v_board_m_s``    (K, 2)    pen tip velocity in board coordinates, m/s (``J(q) dq``)
``w_board_m``      (K,)      pen tip height above the board plane, m
``guide_board_m``  (K, 2)    where the guiding hand was at each sample, m
=================  ========  ===========================================================

An episode interrupted before its end is kept as ``demo_NNN_partial.npz`` (and flagged in
``meta.json``); `load_trajectories` reads only complete ``demo_NNN.npz`` files.

A demo's index ``NNN`` is its name for good: `delete_demos` removes files without renaming the
others, moves their ``meta.json`` entries to ``deleted_episodes``, and a new recording takes the
index after every one the folder has used, deleted ones included (a model's provenance or a
person's note "demo 2" never comes to mean another stroke).
"""

import glob
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np

from robot_app.ds.data import Trajectory
from robot_app.errors import UserError, describe, file_error, reading, require_regular_file
from robot_app.io.atomic import npz_bytes, sync_folder, write_bytes_exclusive, write_json_atomic
from robot_app.io.calibration import utc_now
from robot_app.io.lock import folder_lock
from robot_app.io.recovery import leftover_pid, note, pid_running
from robot_app.signals import interrupts_deferred

SCHEMA = "robot_app.demos"
SCHEMA_VERSION = 1
META_NAME = "meta.json"
DELETE_JOURNAL_NAME = ".delete-journal.json"  # a delete's decided file list, until its meta.json is rewritten
DELETE_SCHEMA = "robot_app.demos.delete"
FIGURE_NAME = "strokes.png"  # `show`'s default figure of the folder's demos (replaced with them by --force)
DEMO_RE = re.compile(r"^demo_(\d{3,})\.npz$")
ANY_DEMO_RE = re.compile(r"^demo_(\d{3,})(_partial)?\.npz$")
ZIP_MAGIC = b"PK\x03\x04"  # every .npz is a zip archive
RATE_TOL = 1e-6  # relative tolerance of the sample period against meta's rate
# name -> trailing shape (K, *shape); the contract that learn and outside tools rely on
REQUIRED_ARRAYS = {
    "t_s": (),
    "q_rad": (7,),
    "dq_rad_s": (7,),
    "tip_world_m": (3,),
    "p_board_m": (2,),
    "v_board_m_s": (2,),
}
OPTIONAL_ARRAYS = {"w_board_m": (), "guide_board_m": (2,)}
# The physical range of the arrays that learning and the figures use, |value| <= bound: a whiteboard cell
# is a few metres, the arm's pen moves well under 2 m/s (values x 1e300, finite, once made learn's
# certificate integrate for minutes). The joint arrays are kept as recorded.
ARRAY_BOUNDS = {"t_s": 1e6, "tip_world_m": 10.0, "p_board_m": 10.0, "v_board_m_s": 10.0, "w_board_m": 10.0,
                "guide_board_m": 10.0}
ARRAY_UNITS = {
    "t_s": "s", "q_rad": "rad", "dq_rad_s": "rad/s", "tip_world_m": "m (base frame)",
    "p_board_m": "m (board u, v)", "v_board_m_s": "m/s (board u, v)", "w_board_m": "m (height above board)",
    "guide_board_m": "m (board u, v)",
}


# ----- reading ------------------------------------------------------------------------------
def read_meta(folder) -> dict:
    """The validated ``meta.json`` of a skill folder."""
    path = Path(folder) / META_NAME
    if not path.is_file():
        raise file_error(path, "missing: not a robot_app demo folder (record one with `python -m robot_app record`)")
    try:
        meta = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise file_error(path, f"not valid JSON ({describe(e)})")
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        raise file_error(path, f"not a robot_app demos meta file (schema {SCHEMA!r} expected)")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise file_error(path, f"schema version {meta.get('schema_version')!r}, this robot_app reads {SCHEMA_VERSION}")
    rate = meta.get("sample_rate_hz")
    if not isinstance(rate, (int, float)) or isinstance(rate, bool) or not 0 < rate < float("inf"):
        raise file_error(path, f"sample_rate_hz {rate!r} is not a positive number")
    episodes = meta.setdefault("episodes", [])
    if not isinstance(episodes, list) or not all(isinstance(e, dict) for e in episodes):
        raise file_error(path, "episodes is not a list of objects")
    deleted = meta.get("deleted_episodes", [])
    if not isinstance(deleted, list) or not all(isinstance(e, dict) for e in deleted):
        raise file_error(path, "deleted_episodes is not a list of objects")
    return meta


def read_demo(path, sample_rate_hz: float = None) -> dict:
    """Load and validate one demo ``.npz`` (no pickles); returns its arrays by name.

    Parameters
    ----------
    path : path
    sample_rate_hz : float, optional
        If given, the sample times must be exactly ``k / sample_rate_hz``.
    """
    path = Path(path)
    require_regular_file(path, "demo .npz")
    with reading(path, ".npz file"):
        with open(path, "rb") as f:
            magic = f.read(len(ZIP_MAGIC))
        if magic != ZIP_MAGIC:
            raise file_error(path, "not a readable .npz file: it does not start with the zip signature "
                                   "(truncated, overwritten or another format)")
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise file_error(path, f"missing array(s) {', '.join(missing)}")
    K = arrays["t_s"].shape[0] if arrays["t_s"].ndim == 1 else None
    for name, tail in {**REQUIRED_ARRAYS, **OPTIONAL_ARRAYS}.items():
        if name not in arrays:
            continue
        a = arrays[name]
        if K is None or a.shape != (K, *tail):
            raise file_error(path, f"array '{name}' has shape {a.shape}, expected {('K', *tail)} with K = len(t_s)")
        if not np.issubdtype(a.dtype, np.floating):
            raise file_error(path, f"array '{name}' has dtype {a.dtype}, expected floating point")
        if not np.all(np.isfinite(a)):
            raise file_error(path, f"array '{name}' contains NaN or infinite values")
        if name in ARRAY_BOUNDS and np.abs(a).max(initial=0.0) > ARRAY_BOUNDS[name]:
            raise file_error(path, f"array '{name}' reaches {np.abs(a).max():.3g} {ARRAY_UNITS[name].split()[0]}, "
                                   f"beyond the physical range +-{ARRAY_BOUNDS[name]:g}")
    t = arrays["t_s"]
    if K < 2:
        raise file_error(path, f"has {K} samples, need at least 2")
    if np.any(np.diff(t) <= 0):
        raise file_error(path, "t_s is not strictly increasing")
    if sample_rate_hz is not None:
        expected = t[0] + np.arange(K) / sample_rate_hz
        if np.abs(t - expected).max() > RATE_TOL * max(1.0, t[-1]):
            raise file_error(path, f"sample times are not exactly {sample_rate_hz:g} Hz as meta.json says")
    return arrays


def demo_index(path) -> int:
    """The index ``N`` of ``demo_NNN.npz`` or ``demo_NNN_partial.npz`` (`ValueError` for another name)."""
    m = ANY_DEMO_RE.match(Path(path).name)
    if m is None:
        raise ValueError(f"{path}: not a demo_NNN.npz file name")
    return int(m.group(1))


def demo_files(folder, include_partial: bool = False) -> list:
    """Demo files of a folder sorted by index (partial ones only if asked)."""
    pattern = ANY_DEMO_RE if include_partial else DEMO_RE
    files = [p for p in Path(folder).iterdir() if pattern.match(p.name)]
    return sorted(files, key=demo_index)


def next_demo_index(folder, meta: dict) -> int:
    """The index a new episode gets: one more than any the folder has used (files, entries, deleted entries)."""
    used = [demo_index(p) for p in demo_files(folder, True)] if Path(folder).is_dir() else []
    used += [demo_index(e["file"]) for e in [*meta.get("episodes", []), *meta.get("deleted_episodes", [])]
             if isinstance(e, dict) and ANY_DEMO_RE.match(str(e.get("file", "")))]
    return max(used, default=-1) + 1


def open_demo_folder(folder, include_partial: bool = False):
    """A skill folder's ``meta.json`` and its demo files (sorted); one-line error if no folder.

    A delete interrupted by a kill is completed first (under the folder's lock).
    """
    folder = Path(folder)
    note(recover_skill(folder))
    if not folder.is_dir():
        raise file_error(folder, "demo folder not found")
    if _delete_pending(folder):
        with folder_lock(folder), interrupts_deferred():
            finish_interrupted_delete(folder)
    return read_meta(folder), demo_files(folder, include_partial)


def _aside_folders(folder: Path) -> list:
    """The ``.<skill>.replaced-PID/`` folders beside `folder`, with their pids: ``[(path, pid)]``."""
    if not folder.parent.is_dir():
        return []
    found = [(p, leftover_pid(p.name, "-")) for p in folder.parent.glob(f".{glob.escape(folder.name)}.replaced-*")]
    return sorted((p, pid) for p, pid in found if pid is not None and p.is_dir())


def recover_skill(folder) -> list:
    """Undo what a killed ``record --force`` of `folder` left (its writer no longer runs); one line each.

    Such a session had moved the old demos aside and was recording new ones: as on Ctrl-C, the
    old demos go back and the session's episodes move to ``<skill>.interrupted/``. Temporary
    files of a killed episode write are deleted (under the lock no writer is mid-write).
    """
    folder = Path(folder)
    lines = []
    for aside, pid in _aside_folders(folder):
        if pid_running(pid):
            continue
        with folder_lock(folder), interrupts_deferred():
            if not aside.is_dir():  # another command recovered it meanwhile
                continue
            kept = _put_back(folder, aside)
        where = f"; its episodes are in {kept}" if kept else ""
        lines.append(f"{folder}: undid an interrupted record --force (pid {pid}): the old demos are back{where}")
    if folder.is_dir() and any(folder.glob(".*.tmp")):
        with folder_lock(folder):
            for tmp in folder.glob(".*.tmp"):
                tmp.unlink()
                lines.append(f"{folder}: deleted {tmp.name}, left by a killed writer")
    return lines


def _refuse_another_force(folder: Path) -> None:
    """One ``record --force`` replaces a skill at a time: refuse while another living one has its old demos aside."""
    others = [pid for _, pid in _aside_folders(folder) if pid != os.getpid() and pid_running(pid)]
    if others:
        raise file_error(folder, f"another record --force (pid {others[0]}) is replacing it now; "
                                 "wait for it to finish or choose another --skill")


def _content(folder) -> list:
    """The demos, meta.json and the figure drawn from them: what a --force session replaces."""
    return [*demo_files(folder, include_partial=True),
            *(folder / name for name in (META_NAME, FIGURE_NAME) if (folder / name).exists())]


def _put_back(folder: Path, aside: Path):
    """Move `folder`'s content to ``<skill>.interrupted/`` (returned; None if empty) and `aside`'s back."""
    new = _content(folder) if folder.is_dir() else []
    kept_in = None
    if new:
        kept_in = _free_folder(folder.parent, f"{folder.name}.interrupted")
        kept_in.mkdir()
        for f in new:
            os.rename(f, kept_in / f.name)
    _return_aside(folder, aside)
    return kept_in


def _return_aside(folder: Path, aside: Path) -> None:
    """Move what `aside` holds back into `folder` and remove `aside`."""
    folder.mkdir(exist_ok=True)
    for f in _content(aside):
        os.rename(f, folder / f.name)
    shutil.rmtree(aside)


def load_trajectories(folder):
    """Every complete demo of a skill folder as board-frame trajectories, plus its metadata.

    Parameters
    ----------
    folder : path
        ``demos/<skill>/``.

    Returns
    -------
    trajectories : list of Trajectory
        ``Trajectory(t_s, x=p_board_m, x_dot=v_board_m_s)`` per demo, metres and m/s.
    meta : dict
        The folder's ``meta.json``.
    """
    trajectories, meta, _ = load_demo_set(folder)
    return trajectories, meta


def load_demo_set(folder, indices=None):
    """The complete demos of a skill folder (those of `indices`, the NNN of ``demo_NNN.npz``, if given).

    Returns
    -------
    trajectories : list of Trajectory
        As `load_trajectories`, in the order of `indices` (default: by index).
    meta : dict
        The folder's ``meta.json``.
    files : list of Path
        The file of each trajectory.
    """
    meta, files = open_demo_folder(folder)
    if not files:
        partial = demo_files(folder, include_partial=True)
        hint = f" (only {len(partial)} partial episode(s))" if partial else ""
        raise file_error(folder, f"contains no complete demo_NNN.npz{hint}")
    if indices is not None:
        by_index = {demo_index(f): f for f in files}
        bad = [i for i in indices if i not in by_index]
        if bad:
            raise file_error(folder, f"has complete demos {', '.join(map(str, by_index))}, not "
                                     f"{', '.join(map(str, bad))} (indices are the NNN of demo_NNN.npz)")
        files = [by_index[i] for i in indices]
    trajectories = []
    for f in files:
        a = read_demo(f, meta["sample_rate_hz"])
        try:
            trajectories.append(Trajectory(a["t_s"], a["p_board_m"], a["v_board_m_s"]))
        except UserError as e:
            raise file_error(f, str(e))
    return trajectories, meta, files


# ----- writing ------------------------------------------------------------------------------
class DemoWriter:
    """Adds episodes to a skill folder; safe against concurrent writers and interrupts.

    Every episode is written under the folder's advisory lock (`robot_app.io.lock`): its
    index is claimed exclusively (a ``demo_NNN.npz`` is never replaced, even by a writer that
    ignores the lock) and ``meta.json`` is re-read, extended and rewritten atomically, so two
    recorders into one skill lose nothing. With `force`, the first episode moves the old
    demos and ``meta.json`` aside (``.<skill>.replaced-<pid>/`` beside the folder); they are
    deleted only when the session ends normally. Use it as a context manager::

        with DemoWriter(folder, meta, force=True) as writer:
            writer.write_episode(arrays, info, partial=False)

    Leaving the block by an exception (Ctrl-C, SIGTERM, an error) keeps every episode written
    so far and, for `force`, puts the old content back and moves this session's episodes to
    ``<skill>.interrupted/`` beside it (`kept_in`).

    Parameters
    ----------
    folder : path
        ``demos/<skill>/``; created if missing, extended if it holds demos already.
    meta : dict
        Session metadata (schema, robot, rates, calibration, ...) without ``episodes``.
    force : bool
        Replace the folder's demos and meta.json by this session's (see above).
    """

    def __init__(self, folder, meta: dict, force: bool = False):
        self.folder = Path(folder)
        self.meta_path = self.folder / META_NAME
        self.force = force
        self.session_meta = {k: v for k, v in meta.items() if k != "episodes"}
        self.meta = {**self.session_meta, "episodes": []}
        self.kept_in = None  # where an interrupted --force session's episodes went
        self._aside = None  # where the old content waits during a --force session
        if self.folder.exists() and not self.folder.is_dir():
            raise file_error(self.folder, "exists and is not a folder")
        note(recover_skill(self.folder))
        if force:
            _refuse_another_force(self.folder)
        else:
            self._existing_meta()  # a folder that cannot be extended is refused before recording

    def __enter__(self) -> "DemoWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """End of a session: commit a `force` replacement, or undo it if ended by an exception."""
        if self._aside is None:
            return
        with folder_lock(self.folder), interrupts_deferred():
            if exc_type is None:
                shutil.rmtree(self._aside)
            else:
                self._restore_old()
        self._aside = None

    # ----- under the lock ---------------------------------------------------------------------
    def _existing_meta(self):
        """The folder's meta.json (None if it has none), checked against this session."""
        if not self.folder.is_dir() or not (self.meta_path.exists() or demo_files(self.folder, True)):
            return None
        old = read_meta(self.folder)
        if old["sample_rate_hz"] != self.session_meta["sample_rate_hz"]:
            raise file_error(self.meta_path, f"skill recorded at {old['sample_rate_hz']:g} Hz, this session at "
                                             f"{self.session_meta['sample_rate_hz']:g} Hz: use another --skill or "
                                             f"--force")
        old_cal, new_cal = (m.get("calibration") for m in (old, self.session_meta))
        if isinstance(old_cal, dict) and isinstance(new_cal, dict) and old_cal.get("sha256") != new_cal.get("sha256"):
            raise file_error(self.meta_path, f"skill recorded with another calibration ({old_cal.get('path')}, "
                                             f"sha256 {str(old_cal.get('sha256'))[:12]}), this session uses "
                                             f"{new_cal.get('path')} (sha256 {str(new_cal.get('sha256'))[:12]}): "
                                             "its demos would mix two boards; use another --skill or --force")
        return old

    def _move_old_aside(self) -> None:
        _refuse_another_force(self.folder)
        old = _content(self.folder) if self.folder.is_dir() else []
        self._aside = self.folder.parent / f".{self.folder.name}.replaced-{os.getpid()}"
        try:
            self._aside.mkdir(parents=True)
            for f in old:
                os.rename(f, self._aside / f.name)
        except OSError as e:
            _return_aside(self.folder, self._aside)  # the ones moved go back; nothing was recorded yet
            self._aside = None
            raise file_error(self.folder, f"cannot move the old demos aside for --force ({describe(e)}); "
                                          "nothing was changed") from None

    def _restore_old(self) -> None:
        self.kept_in = _put_back(self.folder, self._aside)

    def write_episode(self, arrays: dict, info: dict, partial: bool = False) -> Path:
        """Write one episode's arrays and add its entry to meta.json (both atomically, under the lock).

        Parameters
        ----------
        arrays : dict of ndarray
            At least `REQUIRED_ARRAYS`, sampled at the session's rate.
        info : dict
            Episode metadata (source, seed, ...), stored in ``meta.json``'s episode list.
        partial : bool
            The episode was interrupted: named ``demo_NNN_partial.npz``.

        Returns
        -------
        Path
            The episode's file.
        """
        data = npz_bytes({k: np.asarray(v, dtype=float) for k, v in arrays.items()})
        t = np.asarray(arrays["t_s"])
        with folder_lock(self.folder), interrupts_deferred():
            if self.folder.is_dir():
                finish_interrupted_delete(self.folder)
            if self.force and self._aside is None:
                self._move_old_aside()
            self.folder.mkdir(parents=True, exist_ok=True)
            old = self._existing_meta()
            meta = {**self.session_meta, "episodes": []}
            if old is not None:
                meta.update(created_utc=old.get("created_utc", meta.get("created_utc")), episodes=old["episodes"])
                if old.get("deleted_episodes"):
                    meta["deleted_episodes"] = old["deleted_episodes"]
            index = next_demo_index(self.folder, meta)
            while True:
                name = f"demo_{index:03d}{'_partial' if partial else ''}.npz"
                try:
                    write_bytes_exclusive(self.folder / name, data)
                    break
                except FileExistsError:
                    index += 1
            meta["episodes"].append({"file": name, **info, "samples": int(len(t)),
                                     "duration_s": float(t[-1] - t[0]) if len(t) else 0.0, "partial": bool(partial)})
            meta["updated_utc"] = info.get("created_utc", meta.get("created_utc"))
            write_json_atomic(self.meta_path, meta)
        self.meta = meta
        return self.folder / name


def _free_folder(root: Path, stem: str) -> Path:
    """``root/stem``, or ``root/stem_2``, ... whichever does not exist yet."""
    folder, k = root / stem, 2
    while folder.exists():
        folder, k = root / f"{stem}_{k}", k + 1
    return folder


# ----- listing and deleting -----------------------------------------------------------------
def path_length_m(p_board_m) -> float:
    """Length of the polyline through (K, 2) board points, m."""
    return float(np.linalg.norm(np.diff(np.asarray(p_board_m), axis=0), axis=1).sum())


def peak_speed_m_s(v_board_m_s) -> float:
    """Largest norm of (K, 2) board velocities, m/s."""
    return float(np.linalg.norm(np.asarray(v_board_m_s), axis=1).max())


def source_kind(source: str) -> str:
    """``lasa:GShape:0 -> lasa``, ``strokes/s.csv(+noise1) -> csv``, ``mouse -> mouse``; ``?`` if unknown."""
    source = str(source or "?")
    if source.startswith("lasa:"):
        return "lasa"
    if source.split("+noise")[0].lower().endswith(".csv"):
        return "csv"
    return source


def list_demos(folder) -> list:
    """One plain (JSON-ready) row per demo file of a skill folder, partial ones included, by index.

    A file that does not load is listed with its `problem` (and None figures), so that it can
    be seen and deleted. No lock is taken (a recording's loop is never held up by a listing).

    Returns
    -------
    list of dict
        ``index`` (int, the NNN of the name), ``file`` (name), ``path`` (str), ``partial``
        (bool), ``source`` (as recorded in meta.json, ``?`` if absent), ``kind`` (`source_kind`),
        ``created_utc`` (str or None), ``samples`` (int), ``duration_s``, ``path_length_m``,
        ``peak_speed_m_s`` (floats; board frame, measured ``v_board_m_s``), ``problem`` (str or None).
    """
    meta, files = open_demo_folder(folder, include_partial=True)
    entries = {e.get("file"): e for e in meta["episodes"]}
    rows = []
    for f in files:
        entry = entries.get(f.name, {})
        row = {"index": demo_index(f), "file": f.name, "path": str(f), "partial": f.name.endswith("_partial.npz"),
               "source": str(entry.get("source", "?")), "kind": source_kind(entry.get("source")),
               "created_utc": entry.get("created_utc"), "samples": None, "duration_s": None,
               "path_length_m": None, "peak_speed_m_s": None, "problem": None}
        try:
            a = read_demo(f, meta["sample_rate_hz"])
        except UserError as e:
            if not f.exists():  # deleted since the folder was listed (a reader takes no lock)
                continue
            row["problem"] = str(e)
        else:
            row.update(samples=int(len(a["t_s"])), duration_s=float(a["t_s"][-1] - a["t_s"][0]),
                       path_length_m=path_length_m(a["p_board_m"]), peak_speed_m_s=peak_speed_m_s(a["v_board_m_s"]))
        rows.append(row)
    return rows


def delete_demos(folder, indices, wait: bool = True, on_wait=None) -> list:
    """Delete demos of a skill folder by index (``demo_NNN.npz`` or ``demo_NNN_partial.npz``).

    All or nothing: every index is checked first (an int >= 0, given once, naming a file of the
    folder); one bad index raises `UserError` and deletes nothing. Then, under the folder's lock
    (the one every episode write takes, so a running recording's next episode waits, and is
    added after) and with Ctrl-C / SIGTERM deferred, the decision is written to a journal, the
    files are removed, their ``meta.json`` entries move to ``deleted_episodes`` and the journal
    goes. Killed in between (kill -9, power loss), the next reader or writer of the folder
    completes the delete (`finish_interrupted_delete`). The other demos keep their names; the
    folder stays a valid skill, empty if every demo was deleted.

    Parameters
    ----------
    folder : path
        ``demos/<skill>/``.
    indices : iterable of int
        The ``NNN`` of the files to delete.
    wait : bool
        Wait for the folder's lock if another process holds it; otherwise refuse at once.
    on_wait : callable () -> None, optional
        Called once before waiting for the lock (see `robot_app.io.lock.folder_lock`).

    Returns
    -------
    list of Path
        The files deleted, by index.
    """
    folder = Path(folder)
    if isinstance(indices, (str, bytes, int, np.integer)) or not hasattr(indices, "__iter__"):
        raise file_error(folder, f"demo indices {indices!r}: expected a list of whole numbers; nothing deleted")
    indices = list(indices)
    if not folder.is_dir():
        raise file_error(folder, "demo folder not found; nothing deleted")
    with folder_lock(folder, wait=wait, what="a recording or another delete", on_wait=on_wait), \
            interrupts_deferred():
        finish_interrupted_delete(folder)
        read_meta(folder)  # a meta.json that cannot be read cannot be kept consistent: refuse before deleting
        doomed = _files_of(folder, indices)
        write_json_atomic(folder / DELETE_JOURNAL_NAME, {"schema": DELETE_SCHEMA, "deleted_utc": utc_now(),
                                                         "files": [f.name for f in doomed]})
        sync_folder(folder)  # the decision is on disk before the first file goes
        finish_interrupted_delete(folder)
    return doomed


def _files_of(folder: Path, indices: list) -> list:
    """The demo files of `indices` (all of them valid, or a `UserError` naming the bad ones)."""
    by_index = {}
    for f in demo_files(folder, include_partial=True):
        by_index.setdefault(demo_index(f), []).append(f)
    have = ", ".join(map(str, sorted(by_index))) or "none"
    if not indices:
        raise file_error(folder, "no demo index given; nothing deleted")
    for i in indices:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 0:
            raise file_error(folder, f"demo index {i!r} is not a whole number >= 0; nothing deleted")
    repeated = sorted({int(i) for i in indices if indices.count(i) > 1})
    if repeated:
        raise file_error(folder, f"demo index {', '.join(map(str, repeated))} given more than once; nothing deleted")
    missing = [int(i) for i in indices if int(i) not in by_index]
    if missing:
        raise file_error(folder, f"no demo {', '.join(map(str, missing))} (demos here: {have}); nothing deleted")
    return [f for i in sorted(int(i) for i in indices) for f in by_index[i]]


def _journal_temporaries(folder: Path) -> list:
    return list(folder.glob(f".{DELETE_JOURNAL_NAME}.*.tmp"))


def _delete_pending(folder: Path) -> bool:
    """A delete's journal, or the temporary of one, is in `folder` (left by a kill)."""
    return (folder / DELETE_JOURNAL_NAME).exists() or bool(_journal_temporaries(folder))


def finish_interrupted_delete(folder) -> None:
    """Complete the delete whose journal is in `folder`, if any; call it holding the folder's lock.

    Idempotent: files already gone are skipped and entries already moved are not moved twice.
    A temporary journal left by a kill before the journal was complete is removed (the delete
    had not been decided, so the folder is unchanged).
    """
    folder = Path(folder)
    for tmp in _journal_temporaries(folder):
        tmp.unlink()
    journal = folder / DELETE_JOURNAL_NAME
    if not journal.exists():
        return
    with reading(journal, "delete journal"):
        plan = json.loads(journal.read_bytes().decode("utf-8"))
        names, when = plan["files"], plan["deleted_utc"]
    if plan.get("schema") != DELETE_SCHEMA or not isinstance(names, list) or \
            not all(isinstance(n, str) and ANY_DEMO_RE.match(n) for n in names):
        raise file_error(journal, "not a robot_app delete journal (remove it if meta.json is as it should be)")
    for name in names:
        (folder / name).unlink(missing_ok=True)
    write_json_atomic(folder / META_NAME, meta_without(read_meta(folder), names, str(when)))
    sync_folder(folder)  # the files are gone and meta.json rewritten before the journal goes
    journal.unlink()


def meta_without(meta: dict, names: list, deleted_utc: str) -> dict:
    """`meta` with the episodes of files `names` moved to ``deleted_episodes`` (stamped); idempotent."""
    gone = set(names)
    entries = {e.get("file"): e for e in meta["episodes"] if e.get("file") in gone}
    deleted = list(meta.get("deleted_episodes", []))
    done = {e.get("file") for e in deleted}
    deleted += [{**entries.get(n, {"file": n}), "deleted_utc": deleted_utc} for n in names if n not in done]
    return {**meta, "episodes": [e for e in meta["episodes"] if e.get("file") not in gone],
            "deleted_episodes": deleted, "updated_utc": deleted_utc}
