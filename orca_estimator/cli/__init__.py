"""The package's command-line tools (console scripts in setup.py)."""

from __future__ import annotations

import sys


def write_failed(prog: str, exc: OSError, what: str = "its outputs") -> int:
    """Say in one line that an output could not be written (the disk is full, say), naming
    the file where the error does not; the tool's exit status, 1."""
    where = "" if exc.filename else f"cannot write {what}: "
    print(f"{prog}: {where}{exc}", file=sys.stderr)
    return 1
