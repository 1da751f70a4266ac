"""The one exception type that the CLI turns into a one-line message, and the one place that
maps what damaged input raises to it."""

import contextlib
import pickle
import struct
import zipfile
import zlib


class UserError(Exception):
    """An expected failure caused by the user's input (a file, an argument, a pose).

    The message is one line that names the file or argument and the problem, e.g.
    ``"demos/x/demo_000.npz: array 'p_board_m' has shape (10, 3), expected (K, 2)"``.
    """


# What readers of damaged or foreign files raise (truncation, bit flips, wrong types, ...).
DAMAGED_INPUT = (OSError, EOFError, ValueError, TypeError, KeyError, IndexError, AttributeError, RuntimeError,
                 OverflowError, MemoryError, UnicodeDecodeError, zipfile.BadZipFile, zlib.error, struct.error,
                 pickle.UnpicklingError)
DETAIL_CHARS = 100  # longest library message quoted in an error line


def file_error(path, problem: str) -> UserError:
    """Build a `UserError` whose message starts with the file's path, on one line (values quoted
    from a damaged file may hold line breaks)."""
    return UserError(f"{path}: {' '.join(str(problem).split())}")


def describe(exc: BaseException) -> str:
    """``"TypeName: first line of the message"`` (cut to `DETAIL_CHARS`), safe for empty messages."""
    lines = str(exc).strip().splitlines()
    text = lines[0][:DETAIL_CHARS] if lines else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def require_regular_file(path, what: str) -> None:
    """Refuse a path that exists but is not a regular file (a FIFO or a device would block or never end),
    before opening it."""
    import os
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return  # missing or unreadable: the reader's own open says so, in its words
    if not stat.S_ISREG(mode):
        kind = "a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "not a regular file"
        raise file_error(path, f"is {kind}; expected a {what} file")


@contextlib.contextmanager
def reading(path, what: str):
    """Turn any exception that damaged input raises inside the block into one `UserError` line.

    Parameters
    ----------
    path : path
        The file being read (named in the message).
    what : str
        What it should have been, e.g. ``"demo .npz file"``.

    Examples
    --------
    >>> with reading("m.pt", "model file"):  # doctest: +SKIP
    ...     d = torch.load("m.pt", weights_only=True)
    """
    try:
        yield
    except UserError:
        raise
    except FileNotFoundError:
        raise file_error(path, "not found") from None
    except DAMAGED_INPUT as e:
        raise file_error(path, f"not a readable {what} ({describe(e)})") from None
