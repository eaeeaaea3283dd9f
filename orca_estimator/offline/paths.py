"""Output paths of the offline tools: never one that writes over the tool's own input."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path


def writes_over(out: str | Path, inputs: Iterable[str | Path]) -> bool:
    """Whether writing `out` (a file, or a folder it creates) would write over one of `inputs`
    (files or bag folders): the same path, or a folder around one."""
    target = Path(out).resolve()
    return any(target == p or target in p.parents
               for p in (Path(i).resolve() for i in inputs))
