"""SIGTERM behaves like Ctrl-C everywhere; short critical sections defer both.

`main` installs `sigterm_as_interrupt` once, so a killed process unwinds exactly as an
interrupted one does: ``finally`` blocks and context managers run, temporary files are
removed, workers stopped and partial data kept where that is the contract.
"""

import contextlib
import ctypes
import os
import signal
import threading

INTERRUPTS = (signal.SIGINT, signal.SIGTERM)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def install_sigterm_as_interrupt() -> None:
    """Make SIGTERM raise KeyboardInterrupt in the main thread (no-op elsewhere)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_interrupt)


def leave_interrupts_to_parent() -> None:
    """In a pool's worker process: ignore Ctrl-C (a terminal sends it to the whole group); the parent stops the pool.

    Interrupted while it sends a result, a worker would leave half a message in the pool's
    result pipe, which the pool's reader thread then waits on forever.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _exit_interrupted(signum, frame):
    os.write(2, b"interrupted\n")
    os._exit(130)


def exit_quietly_on_interrupt() -> None:
    """Until `interrupts_raise`: Ctrl-C or SIGTERM ends the process at once with "interrupted" and
    status 130 (the first half second of a command is imports; nothing is written yet)."""
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _exit_interrupted)
    signal.signal(signal.SIGTERM, _exit_interrupted)


_seen = threading.Event()  # a Ctrl-C arrived after `interrupts_raise`


def _note_and_raise(signum, frame):
    _seen.set()
    raise KeyboardInterrupt


def interrupts_raise() -> None:
    """Ctrl-C raises KeyboardInterrupt again (undoes `exit_quietly_on_interrupt`), noting that it came
    (`interrupt_seen`); SIGTERM too, from `install_sigterm_as_interrupt`."""
    if signal.getsignal(signal.SIGINT) is _exit_interrupted:
        signal.signal(signal.SIGINT, _note_and_raise)


def interrupt_seen() -> bool:
    """Whether a Ctrl-C came since `interrupts_raise`: a C extension being imported then (numpy's)
    turns the KeyboardInterrupt into an ImportError."""
    return _seen.is_set()


PR_SET_PDEATHSIG = 1  # prctl option (linux/prctl.h): the signal a process gets when its parent dies


def die_with_parent(parent_pid: int = None, sig: int = signal.SIGKILL) -> None:
    """In a child process: have the kernel send `sig` when the parent dies (kill -9 included).

    Call it first thing in a worker (a pool's initializer). Linux only (``prctl``); elsewhere a
    no-op. `parent_pid` is the pid that started the worker: when given and already gone (it died
    before the call), the worker exits at once instead of living on under another parent.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return
    if prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        return
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Within the block, SIGTERM raises KeyboardInterrupt; the old handler is restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def interrupts_deferred():
    """Block SIGINT and SIGTERM inside the block (a few renames); a pending one is delivered after."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, INTERRUPTS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def complete_length(rows: dict) -> int:
    """How many samples every per-sample list of `rows` has.

    Records appended one list at a time (a sample's joints, then its tip, ...) can be
    interrupted between two appends; the sample cut short is not counted.
    """
    return min((len(v) for v in rows.values()), default=0)


def complete_rows(rows: dict) -> dict:
    """The per-sample lists of `rows` cut to their `complete_length` (dropped, not saved misaligned)."""
    n = complete_length(rows)
    return {k: v[:n] for k, v in rows.items()}
