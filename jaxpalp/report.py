"""Old home of the palpation summaries, kept so that existing imports work.

The plain records and text tables live in :mod:`jaxpalp.summary`. The Fig. 14-style plot
(matplotlib, the ``plot`` extra) is an app and lives with the command line:
``from jaxpalp.cli.report import plot_palpations`` (the core imports nothing from there).
"""

from __future__ import annotations

from .summary import format_sweeps, result_dict, sweep_rows

__all__ = ["format_sweeps", "result_dict", "sweep_rows"]


def __getattr__(name: str):
    if name == "plot_palpations":
        raise AttributeError("jaxpalp.report.plot_palpations moved to the command-line "
                             "package: from jaxpalp.cli.report import plot_palpations")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
