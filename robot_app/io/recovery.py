"""What a killed writer (kill -9, the OOM killer, a power cut) leaves, and how the next command recovers it.

Every writer puts its pid in the names of what it leaves in flight (``.SKILL.replaced-PID/``,
``.NAME.new-PID/``, ``.NAME.XXXX.PID.staged``). A leftover whose pid no longer runs belongs to a
dead writer; the next command that touches the skill, run or model finishes or undoes it,
under the same lock the writers take, and says which on stderr (`note`).
"""

import os
import sys


def pid_running(pid: int) -> bool:
    """Whether a process `pid` exists (a zombie counts as gone)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def leftover_pid(name: str, sep: str):
    """The pid at the end of a leftover's name (``...-1234`` with sep ``-``), or None."""
    tail = name.rsplit(sep, 1)[-1]
    return int(tail) if tail.isdigit() else None


def note(lines) -> None:
    """Tell the user what was recovered (stderr, one line each)."""
    for line in lines:
        print(f"note: {line}", file=sys.stderr)
