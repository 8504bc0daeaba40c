"""Signal processing of sweep recordings (paper Figs. 4, 5, 7; Algorithm 1 lines 11-13, 21).

``process(recording, params=None) -> SweepFeatures`` is the entry point; the pieces
(Savitzky–Golay, ALS baseline, sweeping-period segmentation, tactile localisation) are
public for notebooks and tests.
"""

from .als import asls_baseline, solve_pentadiagonal_spd, whittaker_solve_qr
from .localise import TACTILE_METHODS, tactile_position
from .params import LATERAL_Y, SignalParams
from .process import SweepFeatures, process, process_arrays, process_batch
from .resample import block_mean, fill_nans
from .savgol import savgol_filter
from .segment import sweep_period
from .tactile import baseline_corrected, normalised_map, prominence_map, subtaxel_position
from .tactile_correction import check_tactile_correction, tactile_correction
from .tactile_fit import TactileFit, array_geometry, fit_bump
from .width import peak_width

__all__ = [
    "LATERAL_Y",
    "TACTILE_METHODS",
    "TactileFit",
    "array_geometry",
    "check_tactile_correction",
    "tactile_correction",
    "fit_bump",
    "tactile_position",
    "SignalParams",
    "SweepFeatures",
    "asls_baseline",
    "baseline_corrected",
    "block_mean",
    "fill_nans",
    "normalised_map",
    "peak_width",
    "process",
    "process_arrays",
    "process_batch",
    "prominence_map",
    "savgol_filter",
    "solve_pentadiagonal_spd",
    "subtaxel_position",
    "sweep_period",
    "whittaker_solve_qr",
]
