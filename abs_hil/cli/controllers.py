"""``abs-hil controllers``: the controllers a name reaches, built-in and installed."""

from __future__ import annotations

import argparse

from abs_hil.cli.common import add_format_argument, print_json
from abs_hil.controllers import available


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "controllers",
        help="list the controllers --algo can name, built-in and installed",
        description="List the controllers registered under the entry-point group abs_hil.controllers "
        "(abs-hil's own and installed plug-ins), each with its source. Any other is named as "
        "package.module:Class or path/to/file.py:Class (docs/controllers.md).",
    )
    add_format_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    listed = available()
    if args.format == "json":
        print_json([{"name": a.name, "source": a.source, "target": a.target} for a in listed])
        return 0
    width = max(len(a.name) for a in listed)
    for a in listed:
        print(f"{a.name:<{width}}  {a.source:<10}  {a.target}")
    return 0
