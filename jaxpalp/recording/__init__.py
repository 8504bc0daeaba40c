"""One sweep, measured or simulated: :class:`SweepRecording` and its file formats.

The package keeps one concern per module:

* :mod:`~jaxpalp.recording.constants`: the schema, the rig's declared rates (10 kHz force
  and indentation, 50 Hz x / y, 20 Hz tactile), the validation thresholds, the
  per-direction sweep defaults and the default taxel layout;
* :mod:`~jaxpalp.recording.sweep_recording`: the type (a JAX PyTree built and validated by
  :meth:`SweepRecording.from_arrays`) and :func:`stack_recordings` for ``jax.vmap``;
* :mod:`~jaxpalp.recording.validation`: the checks ``from_arrays`` makes, one phase per
  function (timestamps, rates, missing samples, durations, stiffness, metadata);
* :mod:`~jaxpalp.recording.header`: the schema header of every file and the JSON metadata
  document of the npz and CSV formats;
* one module per file format, each with its layout in its docstring:
  :mod:`~jaxpalp.recording.netcdf` (``save_netcdf`` / ``load_netcdf``, xarray +
  h5netcdf), :mod:`~jaxpalp.recording.npz` (``save_npz`` / ``load_npz``) and
  :mod:`~jaxpalp.recording.csv_dir` (``save_csv_dir`` / ``load_csv_dir``, a lab's own
  data).

Every file carries ``schema = "jaxpalp.sweep_recording"``, ``schema_version = 1``.
"""

from ..grid import DIRECTIONS, PROBE_STIFFNESS_RANGE  # noqa: F401  (old import path)
from .constants import (
    DEFAULT_TACTILE_FULL_SCALE,
    DEFAULT_TAXEL_PITCH_MM,
    DEFAULT_TAXEL_POSITIONS_MM,
    FORCE_RATE_HZ,
    MAX_NAN_FRACTION,
    MIN_DURATION_S,
    NETCDF_ATTRS,
    POSITION_RATE_HZ,
    RATE_TOLERANCE,
    RECORDING_SCHEMA,
    RECORDING_SCHEMA_VERSION,
    SWEEP_DEFAULTS,
    TACTILE_RATE_HZ,
)
from .csv_dir import load_csv_dir, save_csv_dir
from .netcdf import from_xarray, load_netcdf, netcdf_bytes, save_netcdf, to_xarray
from .npz import load_npz, save_npz
from .sweep_recording import SweepRecording, stack_recordings

__all__ = [
    "DEFAULT_TACTILE_FULL_SCALE",
    "DEFAULT_TAXEL_PITCH_MM",
    "DEFAULT_TAXEL_POSITIONS_MM",
    "FORCE_RATE_HZ",
    "MAX_NAN_FRACTION",
    "MIN_DURATION_S",
    "NETCDF_ATTRS",
    "POSITION_RATE_HZ",
    "RATE_TOLERANCE",
    "RECORDING_SCHEMA",
    "RECORDING_SCHEMA_VERSION",
    "SWEEP_DEFAULTS",
    "SweepRecording",
    "TACTILE_RATE_HZ",
    "from_xarray",
    "load_csv_dir",
    "load_netcdf",
    "load_npz",
    "netcdf_bytes",
    "save_csv_dir",
    "save_netcdf",
    "save_npz",
    "stack_recordings",
    "to_xarray",
]
