"""argparse value types that refuse what makes no sense when the arguments are read.

Each returns a parser for ``type=``: counts and seeds are integers with a lower bound, lengths,
speeds, times and scales are finite and positive. argparse turns the ``ArgumentTypeError`` into
the CLI's one-line ``error:`` and exit status 2.
"""

import argparse
import math


def int_at_least(lowest: int):
    """An integer >= `lowest` (``--workers``: 1, ``--random``: 0, ``--seed``: 0)."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < lowest:
            raise argparse.ArgumentTypeError(f"must be >= {lowest}, got {value}")
        return value
    return parse


def finite_float(text) -> float:
    """A finite number (no nan, no inf)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def positive_float(text) -> float:
    """A finite number > 0."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def float_between(lowest: float, highest: float):
    """A finite number in [`lowest`, `highest`] (``--teleop-speed``: 0.001..1 m/s)."""
    def parse(text):
        value = finite_float(text)
        if not lowest <= value <= highest:
            raise argparse.ArgumentTypeError(f"must be between {lowest:g} and {highest:g}, got {text!r}")
        return value
    return parse


def int_between(lowest: int, highest: int):
    """An integer in [`lowest`, `highest`] (``--port``: 0..65535)."""
    at_least = int_at_least(lowest)

    def parse(text):
        value = at_least(text)
        if value > highest:
            raise argparse.ArgumentTypeError(f"must be <= {highest}, got {value}")
        return value
    return parse


def floats(n: int):
    """`n` comma-separated finite numbers, e.g. ``0.6,0,0.75``."""
    def parse(text):
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
        if not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
        return values
    return parse
