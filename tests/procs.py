"""Helpers of the tests that drive the CLI in real processes (signals, pids, temporary files, HTTP)."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TQDM_COUNT = re.compile(r"(\d+)/(\d+) \[")


def cli(cwd, *args, **kw) -> subprocess.Popen:
    """``python -m robot_app ARGS`` in `cwd`, SIGINT at its default (a background shell would ignore it)."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "robot_app", *map(str, args)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), **kw)


def descendants(pid: int) -> set:
    """Pids of every living process below `pid` (from /proc)."""
    children = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def alive(pid: int) -> bool:
    """Whether `pid` runs (a zombie counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def wait_gone(pids, timeout_s: float = 10.0) -> set:
    """Wait until none of `pids` runs; returns those still running at the timeout."""
    deadline = time.monotonic() + timeout_s
    left = {p for p in pids if alive(p)}
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = {p for p in left if alive(p)}
    return left


class Watch:
    """Collects a process's stdout and stderr in threads; `wait_for` polls a predicate on the text so far."""

    def __init__(self, proc):
        import threading

        self.proc, self.out, self.text = proc, "", ""
        self._threads = [threading.Thread(target=self._read, args=(s, k), daemon=True)
                         for s, k in ((proc.stdout, "out"), (proc.stderr, "text"))]
        for t in self._threads:
            t.start()

    def _read(self, stream, attr):
        for chunk in iter(lambda: stream.read(1), ""):
            setattr(self, attr, getattr(self, attr) + chunk)

    def wait_for(self, predicate, timeout_s: float, what: str):
        """Poll ``predicate(self)`` until true; fail if the process exits first or at the timeout."""
        deadline = time.monotonic() + timeout_s
        while not predicate(self):
            assert self.proc.poll() is None, f"exited {self.proc.returncode} before {what}: {self.text[-2000:]}"
            assert time.monotonic() < deadline, f"no {what} within {timeout_s} s: {self.text[-2000:]}"
            time.sleep(0.02)

    def finish(self, timeout_s: float = 60.0) -> str:
        self.proc.wait(timeout=timeout_s)
        for t in self._threads:
            t.join(timeout=5)
        return self.text

    def progress(self) -> int:
        """The last count a tqdm bar printed (``N/TOTAL [``), 0 if none yet."""
        counts = TQDM_COUNT.findall(self.text)
        return int(counts[-1][0]) if counts else 0


def temp_files(folder) -> list:
    """Hidden temporaries (``.name.xxxx.tmp`` / ``.staged`` / ``.mp4``) and staging folders left under `folder`."""
    return [p for p in Path(folder).rglob(".*") if not p.name.endswith(".lock")]


def http_status(url, headers=None):
    """(status, body) of a GET of `url`, error statuses included."""
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}), timeout=5) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()
