"""The constants of a :class:`~jaxpalp.recording.SweepRecording`: its file schema, the
rig's declared sampling rates, the validation thresholds, the per-direction sweep
defaults, the default taxel layout, and the field names the formats share."""

from __future__ import annotations

import numpy as np

RECORDING_SCHEMA = "jaxpalp.sweep_recording"
RECORDING_SCHEMA_VERSION = 1

#: Declared sampling rates of the VLM rig (Hz), paper "VLM probe" section.
FORCE_RATE_HZ = 10_000.0
POSITION_RATE_HZ = 50.0
TACTILE_RATE_HZ = 20.0
#: A stream's mean rate, (n - 1) / (t[-1] - t[0]), must lie within this fraction of the
#: declared rate.
RATE_TOLERANCE = 0.05
#: At most this fraction of a stream's samples may be missing (NaN).
MAX_NAN_FRACTION = 0.01
#: Minimum span of every stream (s): 30 mm of sweep at 30 mm/s.
MIN_DURATION_S = 1.0

#: Commanded sweep defaults per direction (paper, "Sweeping directions"):
#: length (mm), speed (mm/s), indentation (mm).
SWEEP_DEFAULTS: dict[str, dict[str, float]] = {
    "lateral": {
        "commanded_length_mm": 120.0,
        "commanded_speed_mm_per_s": 30.0,
        "commanded_indentation_mm": 25.0,
    },
    "longitudinal": {
        "commanded_length_mm": 120.0,
        "commanded_speed_mm_per_s": 30.0,
        "commanded_indentation_mm": 4.0,
    },
}

#: Centre-to-centre distance of the default taxel layout (mm). Not measured on the VLM
#: probe: a CySkin-like hexagonal module; pass ``taxel_positions`` for a real probe.
DEFAULT_TAXEL_PITCH_MM = 6.0
#: Default taxel layout in the probe frame (mm), shape (7, 2): a centre taxel at the
#: probe's reported (x, y) and a ring of 6 at DEFAULT_TAXEL_PITCH_MM, at 0, 60, ..., 300
#: degrees from the +x axis. Probe-frame axes are parallel to the phantom's x and y (the
#: probe does not turn about z during a sweep); positions are contact points projected
#: on the phantom surface.
DEFAULT_TAXEL_POSITIONS_MM: np.ndarray = np.concatenate(
    [
        np.zeros((1, 2)),
        DEFAULT_TAXEL_PITCH_MM
        * np.stack(
            [np.cos(np.deg2rad(60.0 * np.arange(6))), np.sin(np.deg2rad(60.0 * np.arange(6)))],
            axis=1,
        ),
    ]
)
DEFAULT_TAXEL_POSITIONS_MM.flags.writeable = False
#: Default tactile full scale (tactile units): readings are normalised, 1 = full scale.
DEFAULT_TACTILE_FULL_SCALE = 1.0

#: Optional metadata keys of from_arrays and their netCDF / JSON attribute names.
NETCDF_ATTRS = (
    "direction",
    "stiffness_nm_per_rad",
    "commanded_start_x_mm",
    "commanded_start_y_mm",
    "commanded_length_mm",
    "commanded_speed_mm_per_s",
    "commanded_indentation_mm",
    "tissue_id",
    "force_rate_hz",
    "position_rate_hz",
    "tactile_rate_hz",
    "tactile_full_scale",
)
#: The keyword arguments ``SweepRecording.from_arrays`` takes besides the streams.
METADATA_KEYS = (
    "commanded_start_mm",
    "commanded_length_mm",
    "commanded_speed_mm_per_s",
    "commanded_indentation_mm",
    "tissue_id",
    "force_rate_hz",
    "position_rate_hz",
    "tactile_rate_hz",
    "tactile_full_scale",
    "extra",
)
#: The streams (arrays named like ``from_arrays``'s arguments), as the npz format stores
#: them.
STREAM_FIELDS = (
    "force_time",
    "force",
    "indentation",
    "position_time",
    "x",
    "y",
    "tactile_time",
    "tactile",
    "taxel_positions",
)
#: The PyTree leaves of a recording: the streams and the per-sweep numbers.
ARRAY_FIELDS = STREAM_FIELDS + (
    "stiffness",
    "commanded_start_mm",
    "commanded_length_mm",
    "commanded_speed_mm_per_s",
    "commanded_indentation_mm",
)
#: The static (PyTree metadata) fields of a recording.
STATIC_FIELDS = (
    "direction",
    "tissue_id",
    "force_rate_hz",
    "position_rate_hz",
    "tactile_rate_hz",
    "tactile_full_scale",
    "extra",
)
