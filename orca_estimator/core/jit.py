"""Optional compilation of the filter's hot path with numba (filters/compiled.py).

`register_jitable` marks a plain-Python function that numba may also compile inline into a
kernel: called from Python it is the function itself, unchanged. Without numba, or with
ORCA_COMPILED=0 in the environment, nothing is compiled and the filters run the plain-Python
code, which stays the reference the compiled kernels are tested against."""

from __future__ import annotations

import os

try:
    from numba.extending import register_jitable
except ImportError:  # numba missing: the plain-Python path only
    def register_jitable(fn):
        return fn

    NUMBA = False
else:
    NUMBA = True

# read at call time (jit.COMPILED), so that one switch turns every kernel off
COMPILED = NUMBA and os.environ.get("ORCA_COMPILED", "1") != "0"
