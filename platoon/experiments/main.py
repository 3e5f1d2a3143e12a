"""``platoon-experiment NAME``: experiments of many simulator runs.

A thin dispatcher: each experiment is a module of this package that adds its subcommand
(``add_parser(subparsers)``, which sets ``run`` as the subcommand's default) and runs it
(``run(args) -> int``). A bad input ends with exit status 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable, Sequence
from typing import Protocol, cast

from platoon.cmdline import Parser, StopOnce, guarded

# One line per experiment (the module, imported when the command line is built).
COMMANDS = (
    "platoon.experiments.stability",
    "platoon.experiments.sweep",
    "platoon.experiments.falsify",
    "platoon.experiments.energy",
)  # fmt: skip


class Command(Protocol):
    def add_parser(self, subparsers: argparse._SubParsersAction[Parser]) -> None: ...

    def run(self, args: argparse.Namespace) -> int: ...


def parser() -> Parser:
    p = Parser(prog="platoon-experiment", description="Experiments of many simulator runs.")
    sub = p.add_subparsers(dest="command", required=True, metavar="NAME", parser_class=Parser)
    for name in COMMANDS:
        cast(Command, importlib.import_module(name)).add_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    # SIGTERM (a scheduler, kill) ends an experiment as Ctrl-C does: what finished is kept.
    StopOnce().install()
    run: Callable[[argparse.Namespace], int] = args.run
    return guarded(lambda: run(args))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
