"""``platoon-experiment NAME``: a thin dispatcher; each experiment registers its subcommand
with ``add_parser(subparsers)`` and runs through the ``run(args)`` it sets as the default."""

from __future__ import annotations

from collections.abc import Sequence

from platoon.cmdline import Parser, guarded
from platoon.experiments import stability


def parser() -> Parser:
    p = Parser(prog="platoon-experiment", description="Multi-run experiments on the simulator.")
    sub = p.add_subparsers(dest="experiment", required=True, metavar="NAME", parser_class=Parser)
    stability.add_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    return guarded(lambda: int(args.run(args)))


if __name__ == "__main__":
    raise SystemExit(main())
