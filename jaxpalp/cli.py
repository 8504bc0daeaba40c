"""The ``jaxpalp`` command: the one composition root allowed to import every package.

Each subcommand lives next to the code it drives, in a module exposing
``register(subparsers)`` that adds its parsers and sets ``func`` (called with the parsed
arguments, returning an exit code). Heavy imports happen inside ``func``, so ``--help``
stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: Modules contributing subcommands, in the order ``--help`` lists them.
COMMAND_MODULES = (
    "jaxpalp.demo",  # demo
    "fitting.cli",  # fit
    "hw.cli",  # palpate, rig-server
    "fitting.transfer_cli",  # transfer
    "fitting.evaluate_cli",  # evaluate
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxpalp",
        description="Autonomous palpation with a variable-stiffness probe (jaxpalp).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:  # that part of the toolkit is not installed in this tree
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"jaxpalp {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
