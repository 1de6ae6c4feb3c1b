"""``trackexp config show``: the resolved configuration a command would run with."""

from __future__ import annotations

import argparse
from typing import Any

from app.cli.common import add_config_args


def register(sub: Any) -> None:
    p = sub.add_parser(
        "config",
        help="show the resolved configuration (defaults, files and --set overrides)",
        description="Print the configuration that run, session and train would use with the "
        "same --config, --lab, --rate and --set flags, as YAML (the same text every record "
        "stores in its config_yaml attribute). An annotated lab file with every key and its "
        "default: examples/lab.yaml.",
    )
    csub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    show = csub.add_parser(
        "show",
        help="print the resolved configuration as YAML",
        description="Print the resolved experiment and lab configuration as YAML.",
    )
    show.add_argument(
        "--section",
        choices=("experiment", "lab"),
        default=None,
        help="print only this section (default: both)",
    )
    add_config_args(show)
    show.set_defaults(func=run_show)


def run_show(args: argparse.Namespace) -> int:
    from app.cli.common import load_configs
    from app.config import dump_yaml

    exp, lab = load_configs(args)
    both = {"experiment": exp, "lab": lab}
    value: Any = both[args.section] if args.section else both
    print(dump_yaml(value), end="")
    return 0
