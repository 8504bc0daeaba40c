"""The ``jaxpalp`` command: the one composition root allowed to import every package.

One module per subcommand (listed in :data:`COMMANDS`), each exposing ``HELP`` (its line
in ``jaxpalp --help``), ``add_arguments(parser)`` and ``run(args) -> exit code``. The
modules import nothing heavy at their top: ``jaxpalp --help`` loads no JAX, and a
command's parser is filled in only for the command being run (its choices may come from
the core, e.g. :data:`jaxpalp.controller.RULES`).

Subcommands: ``demo``, ``fit``, ``palpate``, ``survey``, ``calibrate``, ``process``, ``rig-server``,
``transfer``, ``evaluate``, ``make-default`` (the tool that regenerates the shipped
model), ``view`` (a live browser page of a run log) and ``export`` (a run log to MCAP).
Errors of the user's input (``ValueError``, a missing file, a missing optional extra)
print ``jaxpalp COMMAND: error: ...`` and exit with 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from jaxpalp.extras import MissingExtraError

#: (subcommand, module), in the order ``--help`` lists them.
COMMANDS: tuple[tuple[str, str], ...] = (
    ("demo", "jaxpalp.cli.demo"),
    ("fit", "jaxpalp.cli.fit"),
    ("palpate", "jaxpalp.cli.palpate"),
    ("survey", "jaxpalp.cli.survey"),
    ("calibrate", "jaxpalp.cli.calibrate"),
    ("process", "jaxpalp.cli.process"),
    ("rig-server", "jaxpalp.cli.rig_server"),
    ("transfer", "jaxpalp.cli.transfer"),
    ("evaluate", "jaxpalp.cli.evaluate"),
    ("make-default", "jaxpalp.cli.make_default"),
    ("view", "jaxpalp.cli.view"),
    ("export", "jaxpalp.cli.export"),
)


def _command_of(argv: list[str] | None) -> str | None:
    """The subcommand named in ``argv`` (its first word not starting with -), if any."""
    for a in argv or ():
        if not a.startswith("-"):
            return a
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The ``jaxpalp`` parser.

    Args:
        argv: the arguments about to be parsed; only the subcommand they name gets its
            full parser (the others keep their help line). None: every subcommand's.
    """
    parser = argparse.ArgumentParser(
        prog="jaxpalp",
        description="Autonomous palpation with a variable-stiffness probe (jaxpalp).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    wanted = _command_of(argv)
    for name, module_name in COMMANDS:
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP)
        if argv is None or wanted == name:
            module.add_arguments(p)
            p.set_defaults(func=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``jaxpalp`` on ``argv`` (default: the process's arguments); the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, MissingExtraError) as e:
        print(f"jaxpalp {args.command}: error: {e}", file=sys.stderr)
        return 2
