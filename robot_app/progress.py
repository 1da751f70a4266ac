"""Progress of long work on stderr: a live bar on a terminal, plain lines in a log.

`progress_bar` is what every mode uses. On a terminal (or with ``--progress``) it is a tqdm
bar. When stderr is redirected to a file or a pipe it writes no carriage returns: one plain
line at most every `PLAIN_INTERVAL_S` (what, count, postfix, ETA), so ``learn ... 2>log``
stays readable. ``--quiet`` silences both.
"""

import sys
import time

PLAIN_INTERVAL_S = 10.0  # at most one plain progress line per this many seconds, s
STYLES = ("auto", "bar", "plain")  # auto: a bar on a terminal, plain lines otherwise

_style = "auto"


def set_style(style: str) -> None:
    """Choose how progress is shown for the rest of the process (``--progress`` sets ``"bar"``)."""
    global _style
    if style not in STYLES:
        raise ValueError(f"progress style {style!r}: expected one of {', '.join(STYLES)}")
    _style = style


def progress_bar(total, desc: str, unit: str, disable: bool = False, stream=None, clock=time.monotonic):
    """A progress counter over `total` `unit`s labelled `desc`, shown as the style says.

    Returns an object with tqdm's ``update``, ``set_description``, ``set_postfix``,
    ``set_postfix_str`` and ``close``; it is a context manager.
    """
    stream = sys.stderr if stream is None else stream
    if disable:
        return PlainProgress(total, desc, unit, stream, clock, silent=True)
    if _style == "bar" or (_style == "auto" and _isatty(stream)):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, file=stream, leave=False, dynamic_ncols=True)
    return PlainProgress(total, desc, unit, stream, clock)


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def format_eta(seconds: float) -> str:
    """``"42 s"``, ``"3 min 05 s"`` or ``"?"`` for an unknown time."""
    if not seconds >= 0 or seconds == float("inf"):
        return "?"
    if seconds < 60:
        return f"{seconds:.0f} s"
    return f"{int(seconds // 60)} min {int(seconds % 60):02d} s"


class PlainProgress:
    """tqdm's counting interface, written as one plain line at most every `PLAIN_INTERVAL_S`."""

    def __init__(self, total, desc, unit, stream, clock, silent=False):
        self.total, self.desc, self.unit, self.n = total, desc, unit, 0
        self._stream, self._clock, self._silent = stream, clock, silent
        self._t0 = self._last = clock()
        self._postfix = ""

    def update(self, n: int = 1) -> None:
        self.n += n
        now = self._clock()
        if not self._silent and now - self._last >= PLAIN_INTERVAL_S:
            self._last = now
            self._stream.write(self.line(now) + "\n")
            self._stream.flush()

    def line(self, now: float) -> str:
        """``desc: n/total unit (pct), postfix, ETA ...`` as of time `now`."""
        elapsed = now - self._t0
        count = f"{self.n}/{self.total} {self.unit}" if self.total else f"{self.n} {self.unit}"
        parts = [f"{self.desc}: {count}"]
        if self.total:
            parts[0] += f" ({100 * self.n / self.total:.0f} %)"
        if self._postfix:
            parts.append(self._postfix)
        if self.total and self.n:
            parts.append(f"ETA {format_eta(elapsed * (self.total - self.n) / self.n)}")
        return ", ".join(parts)

    def set_description(self, desc: str) -> None:
        self.desc = desc

    def set_postfix(self, **values) -> None:
        self._postfix = " ".join(f"{k} {v}" for k, v in values.items())

    def set_postfix_str(self, text: str) -> None:
        self._postfix = text

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
