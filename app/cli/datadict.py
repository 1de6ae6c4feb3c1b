"""``trackexp datadict``: write (or check) DATA.md, the data dictionary."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

DEFAULT = Path(__file__).resolve().parents[2] / "DATA.md"


def register(sub: Any) -> None:
    p = sub.add_parser(
        "datadict",
        help="write DATA.md: every dataset, attribute and CSV column with units",
        description="Generate the data dictionary from the record layout and the tables' "
        "column lists.",
    )
    p.add_argument(
        "--out", type=Path, default=DEFAULT, metavar="FILE", help="where (default: DATA.md)"
    )
    p.add_argument(
        "--check",
        action="store_true",
        help="write nothing; exit 1 if FILE differs from what would be generated",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from app.export.datadict import data_dictionary

    text = data_dictionary()
    if args.check:
        current = args.out.read_text(encoding="utf-8") if args.out.is_file() else ""
        if current != text:
            print(f"{args.out}: out of date; run `trackexp datadict`")
            return 1
        print(f"{args.out}: up to date")
        return 0
    args.out.write_text(text, encoding="utf-8")
    print(args.out)
    return 0
