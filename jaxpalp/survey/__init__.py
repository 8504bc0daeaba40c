"""Survey a specimen: find every nodule in an area (none, one or several), with depth and
an honest confidence.

Modules: ``likelihood`` (p_K(F, delta | d, u), the offset axis), ``belief`` (the
occupancy grid of paper beliefs over candidate centres, Eq. 3 at every cell a sweep
reaches), ``planner`` (the next line and stiffness by expected information per second
of rig time, one batched array program), ``depth`` (a found nodule's depth phase: the
single-region palpation's controller on longitudinal lines through its centre),
``session`` (:class:`Surveyor`, the host loop the rig runner and the evaluation share),
``baselines`` (a raster and a GP level-set search, for comparison). docs/survey.md
describes the method.
"""

from .belief import AreaGrid, FoundNodule, SweepEvidence, area_grid, nodules
from .likelihood import OffsetLikelihood, cell_log_lik, check_offset_likelihood
from .planner import RigTime, Thresholds
from .session import Step, Surveyor

__all__ = [
    "AreaGrid",
    "FoundNodule",
    "OffsetLikelihood",
    "RigTime",
    "Step",
    "SweepEvidence",
    "Surveyor",
    "Thresholds",
    "area_grid",
    "cell_log_lik",
    "check_offset_likelihood",
    "nodules",
]
