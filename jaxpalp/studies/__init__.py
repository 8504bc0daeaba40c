"""Evaluation studies in the core package: batched closed-loop episodes
(:mod:`~jaxpalp.studies.episodes`), sensing from raw simulated sweeps
(:mod:`~jaxpalp.studies.trace_sense`) and the metrics of their outcomes
(:mod:`~jaxpalp.studies.metrics`).

The top layer of ``jaxpalp`` under the command line: it may use the core, the simulator
and the lab's files; nothing below imports it.
"""
