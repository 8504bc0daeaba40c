"""Old home of the palpation summaries and plots, kept so that existing imports work.

The plain records and text tables live in :mod:`jaxpalp.summary`; the Fig. 14-style plot
(matplotlib, the ``plot`` extra) lives with the command line in :mod:`jaxpalp.cli.report`
and is loaded from here only when asked for, so importing this module needs no matplotlib.
"""

from __future__ import annotations

from .summary import format_sweeps, result_dict, sweep_rows

__all__ = ["format_sweeps", "plot_palpations", "result_dict", "sweep_rows"]  # noqa: F822


def __getattr__(name: str):
    if name == "plot_palpations":
        from .cli.report import plot_palpations

        return plot_palpations
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
