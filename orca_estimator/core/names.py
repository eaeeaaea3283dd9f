"""Parameter names a node or a params file does not know, with the one each resembles. Its
own module, without numpy: every node's runner uses it, and a recorder needs no numerics."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def unknown_keys(keys: Iterable[str], known: Iterable[str]) -> list[str]:
    """The keys not in `known`, each with the known key it most resembles, where one does: a
    params file's typo is otherwise a value silently left at its default."""
    known = set(known)
    out = []
    for key in sorted(set(keys) - known):
        close = difflib.get_close_matches(key, known, n=1, cutoff=0.8)
        out.append(f"{key} (did you mean {close[0]}?)" if close else key)
    return out
