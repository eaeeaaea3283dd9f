"""Parameter names a node or a params file does not know, with the one each resembles. Its
own module, without numpy: every node's runner uses it, and a recorder needs no numerics."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def closest(key: str, known: Iterable[str]) -> str | None:
    """The known name `key` most resembles, if any is within a letter or two of it."""
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.8)
    return close[0] if close else None


def unknown_keys(keys: Iterable[str], known: Iterable[str]) -> list[str]:
    """The keys not in `known`, each with the known key it most resembles, where one does: a
    params file's typo is otherwise a value silently left at its default."""
    known = set(known)
    out = []
    for key in sorted(set(keys) - known):
        near = closest(key, known)
        out.append(f"{key} (did you mean {near}?)" if near else key)
    return out
