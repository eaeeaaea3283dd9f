"""orca_import_csv: a motion-capture CSV log -> an MCAP bag for orca_replay and orca_identify."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from orca_estimator.offline.csv_import import (
    CsvImportError,
    import_fitting,
    load_maps,
    shipped_maps,
)
from orca_estimator.offline.paths import writes_over


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("csv", type=Path, help="the log")
    ap.add_argument("bag", type=Path, help="the MCAP file to write")
    ap.add_argument("--columns", type=Path, nargs="+", default=None, metavar="MAP",
                    help="column map YAML; given several, the log is read with the one that "
                         "fits it, i.e. reads most of its columns (default: the DART rig's "
                         "two, config/csv_dart.yaml and config/csv_dart_2025.yaml)")
    ap.add_argument("--ns", default="", help="topic namespace, e.g. /car1")
    args = ap.parse_args(argv)
    columns = args.columns or shipped_maps()
    if writes_over(args.bag, [args.csv, *columns]):
        print(f"orca_import_csv: the bag {args.bag} would write over its own input",
              file=sys.stderr)
        return 2
    try:
        used, report = import_fitting(args.csv, load_maps(columns), args.bag, args.ns)
    except (CsvImportError, OSError) as exc:
        print(f"orca_import_csv: {exc}", file=sys.stderr)
        return 2
    if len(columns) > 1:
        print(f"column map: {used}")
    for line in report.lines():
        print(line)
    print(f"wrote {args.bag}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
