import os
import sys

from robot_app.cli import main

# Commands that end without the interpreter's teardown: after `learn` has moved its files into
# place nothing is left to clean up, and tearing down torch took ~0.7 s of every run (measured).
SKIP_TEARDOWN = {"learn"}

if __name__ == "__main__":  # not when a spawned worker process imports this module
    code = main()
    if sys.argv[1:2] and sys.argv[1] in SKIP_TEARDOWN:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
