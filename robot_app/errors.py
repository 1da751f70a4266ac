"""The one exception type that the CLI turns into a one-line message."""


class UserError(Exception):
    """An expected failure caused by the user's input (a file, an argument, a pose).

    The message is one line that names the file or argument and the problem, e.g.
    ``"demos/x/demo_000.npz: array 'p_board_m' has shape (10, 3), expected (K, 2)"``.
    """


def file_error(path, problem: str) -> UserError:
    """Build a `UserError` whose message starts with the file's path."""
    return UserError(f"{path}: {problem}")
