"""One sweep, measured or simulated: :class:`SweepRecording` and its file formats.

A sweep (paper, "Sweeping directions" and Fig. 4) carries three streams on one clock:

* normal force (N) and, optionally, indentation (mm) at 10 kHz (ATI Nano25 F/T sensor);
* the probe's x and y position (mm) at 50 Hz;
* optionally, tactile taxel pressures at 20 Hz, shaped (n_frames, n_taxel) (CySkin).

Each stream has its own timestamps (s). Metadata: the sweep direction, the probe
stiffness (Nm/rad), the commanded start (x, y) (mm), length (mm), speed (mm/s) and
indentation (mm), a tissue / phantom id, the declared sampling rates (Hz), the tactile full
scale (in tactile units; readings at or above it are saturated) and the taxel layout in
the probe frame (mm).

Validation happens once, in :meth:`SweepRecording.from_arrays`: timestamps finite and
strictly increasing, each stream's mean sampling rate within 5 % of its declared rate,
values finite except isolated missing samples (NaN, at most 1 % of a stream; they are kept
as NaN, since nothing measured is altered here, and :func:`jaxpalp.signal.process`
interpolates and flags them), a minimum duration, stiffness in the probe's range. A failure
raises ``ValueError`` naming the field and the expected value.

File formats (all carry ``schema = "jaxpalp.sweep_recording"``, ``schema_version = 1``):

* netCDF (``save_netcdf`` / ``load_netcdf``, xarray + h5netcdf): dimensions
  ``force_sample``, ``position_sample``, ``tactile_frame``, ``taxel``; variables
  ``force_time_s``, ``force_n``, ``indentation_mm`` (optional), ``position_time_s``,
  ``x_mm``, ``y_mm``, ``tactile_time_s``, ``tactile`` (tactile_frame, taxel), ``taxel_x_mm``,
  ``taxel_y_mm`` (optional, together); metadata in global attributes (see
  :data:`NETCDF_ATTRS`), extra user attributes as ``extra_<name>``.
* NumPy ``.npz`` (``save_npz`` / ``load_npz``): the same variable names as arrays plus
  ``metadata_json``, a JSON string of the metadata; read with ``allow_pickle=False``.
* CSV directory (``save_csv_dir`` / ``load_csv_dir``), for a lab's own data:
  ``force.csv`` (header ``time_s,force_n[,indentation_mm]``), ``position.csv``
  (``time_s,x_mm,y_mm``), optional ``tactile.csv`` (``time_s,taxel_0,...,taxel_<n-1>``) and
  ``taxels.csv`` (``x_mm,y_mm``, one row per taxel), and ``metadata.json`` (``schema``,
  ``schema_version``, ``direction``, ``stiffness_nm_per_rad`` and any of the optional
  metadata keys of :meth:`SweepRecording.from_arrays`). Missing samples are written ``nan``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .grid import DIRECTIONS, PROBE_STIFFNESS_RANGE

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
_METADATA_KEYS = (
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
_ARRAY_FIELDS = (
    "force_time",
    "force",
    "indentation",
    "position_time",
    "x",
    "y",
    "tactile_time",
    "tactile",
    "taxel_positions",
    "stiffness",
    "commanded_start_mm",
    "commanded_length_mm",
    "commanded_speed_mm_per_s",
    "commanded_indentation_mm",
)
_STATIC_FIELDS = (
    "direction",
    "tissue_id",
    "force_rate_hz",
    "position_rate_hz",
    "tactile_rate_hz",
    "tactile_full_scale",
    "extra",
)


@dataclasses.dataclass(frozen=True, eq=False)
class SweepRecording:
    """One sweep's streams and metadata. Build it with :meth:`from_arrays`.

    A JAX PyTree: the arrays (and the per-sweep numbers stiffness and commanded start,
    length, speed, indentation) are leaves; direction, tissue id, declared rates, tactile
    full scale and extra attributes are static. :func:`stack_recordings` stacks
    equal-length recordings along a new leading axis for ``jax.vmap``.

    Attributes:
        force_time: force timestamps (s), shape (n_force,).
        force: normal force (N), shape (n_force,); NaN marks a missing sample.
        indentation: indentation (mm), shape (n_force,), or None.
        position_time: position timestamps (s), shape (n_pos,).
        x: probe x (mm), shape (n_pos,).
        y: probe y (mm), shape (n_pos,).
        tactile_time: tactile timestamps (s), shape (n_frames,), or None.
        tactile: taxel pressures (tactile units), shape (n_frames, n_taxel), or None.
        taxel_positions: taxel (x, y) in the probe frame (mm), shape (n_taxel, 2), or None.
        stiffness: probe stiffness (Nm/rad), a 0-d array.
        commanded_start_mm: commanded start (x, y) (mm), shape (2,).
        commanded_length_mm: commanded sweep length (mm), 0-d.
        commanded_speed_mm_per_s: commanded sweep speed (mm/s), 0-d.
        commanded_indentation_mm: commanded indentation (mm), 0-d.
        direction: "lateral" (sweep along y) or "longitudinal" (along x).
        tissue_id: tissue / phantom identifier.
        force_rate_hz, position_rate_hz, tactile_rate_hz: declared sampling rates (Hz).
        tactile_full_scale: tactile reading at which a taxel saturates (tactile units).
        extra: further attributes, a tuple of sorted (name, value) pairs.
    """

    force_time: Any
    force: Any
    indentation: Any
    position_time: Any
    x: Any
    y: Any
    tactile_time: Any
    tactile: Any
    taxel_positions: Any
    stiffness: Any
    commanded_start_mm: Any
    commanded_length_mm: Any
    commanded_speed_mm_per_s: Any
    commanded_indentation_mm: Any
    direction: str
    tissue_id: str
    force_rate_hz: float
    position_rate_hz: float
    tactile_rate_hz: float
    tactile_full_scale: float
    extra: tuple[tuple[str, Any], ...]

    @classmethod
    def from_arrays(
        cls,
        *,
        direction: str,
        stiffness: float,
        force_time,
        force,
        position_time,
        x,
        y,
        indentation=None,
        tactile_time=None,
        tactile=None,
        taxel_positions=None,
        **metadata,
    ) -> SweepRecording:
        """Build and validate a recording from arrays in s, N, mm.

        Args:
            direction: "lateral" or "longitudinal".
            stiffness: probe stiffness (Nm/rad), within the probe's range 0.65–0.94.
            force_time: force timestamps (s), shape (n_force,), declared 10 kHz.
            force: normal force (N), shape (n_force,).
            position_time: position timestamps (s), shape (n_pos,), declared 50 Hz.
            x: probe x (mm), shape (n_pos,).
            y: probe y (mm), shape (n_pos,).
            indentation: indentation (mm), shape (n_force,), optional.
            tactile_time: tactile timestamps (s), shape (n_frames,), declared 20 Hz;
                required with ``tactile``.
            tactile: taxel pressures, shape (n_frames, n_taxel), optional.
            taxel_positions: taxel (x, y) in the probe frame (mm), shape (n_taxel, 2);
                defaults to :data:`DEFAULT_TAXEL_POSITIONS_MM` when n_taxel == 7.
            **metadata: optional keys: ``commanded_start_mm`` ((x, y), default the first
                position sample), ``commanded_length_mm``, ``commanded_speed_mm_per_s``,
                ``commanded_indentation_mm`` (defaults per direction,
                :data:`SWEEP_DEFAULTS`), ``tissue_id`` (str, default ""),
                ``force_rate_hz``, ``position_rate_hz``, ``tactile_rate_hz`` (declared
                rates, defaults 10 kHz / 50 Hz / 20 Hz), ``tactile_full_scale`` (default
                1.0), ``extra`` (a mapping of str to str / int / float / bool).

        Returns:
            A validated recording holding float64 numpy arrays.

        Raises:
            ValueError: naming the field and the expected value, on any invalid input.
        """
        unknown = sorted(set(metadata) - set(_METADATA_KEYS))
        if unknown:
            raise ValueError(
                f"SweepRecording.from_arrays: unknown metadata {unknown}; expected keys "
                f"among {list(_METADATA_KEYS)} (put anything else in extra={{...}})"
            )
        if direction not in DIRECTIONS:
            raise ValueError(f"direction: expected one of {DIRECTIONS}, got {direction!r}")
        k = _scalar("stiffness", stiffness)
        lo, hi = PROBE_STIFFNESS_RANGE
        if not (lo - 1e-9 <= k <= hi + 1e-9):
            raise ValueError(
                f"stiffness: expected a stiffness in the probe's range [{lo}, {hi}] Nm/rad, "
                f"got {k}"
            )
        rates = {}
        for name, default in (
            ("force_rate_hz", FORCE_RATE_HZ),
            ("position_rate_hz", POSITION_RATE_HZ),
            ("tactile_rate_hz", TACTILE_RATE_HZ),
        ):
            r = _scalar(name, metadata.get(name, default))
            if not r > 0:
                raise ValueError(f"{name}: expected a positive rate (Hz), got {r}")
            rates[name] = r

        ft = _times("force_time", force_time, rates["force_rate_hz"])
        f = _values("force", force, ft.shape, "force_time")
        ind = None
        if indentation is not None:
            ind = _values("indentation", indentation, ft.shape, "force_time")
        pt = _times("position_time", position_time, rates["position_rate_hz"])
        xs = _values("x", x, pt.shape, "position_time")
        ys = _values("y", y, pt.shape, "position_time")
        _check_overlap("position_time", pt, ft)

        tt = tac = taxels = None
        if tactile is None:
            if tactile_time is not None:
                raise ValueError("tactile: expected an array with tactile_time, got None")
            if taxel_positions is not None:
                raise ValueError("taxel_positions: expected None without tactile data")
        else:
            if tactile_time is None:
                raise ValueError("tactile_time: expected timestamps (s) with tactile, got None")
            tt = _times("tactile_time", tactile_time, rates["tactile_rate_hz"])
            tac_raw = np.asarray(tactile, dtype=np.float64)
            if tac_raw.ndim != 2 or tac_raw.shape[0] != tt.shape[0] or tac_raw.shape[1] < 1:
                raise ValueError(
                    f"tactile: expected shape (n_frames={tt.shape[0]}, n_taxel), "
                    f"got {tac_raw.shape}"
                )
            tac = _values("tactile", tac_raw, tac_raw.shape, "tactile_time")
            _check_overlap("tactile_time", tt, ft)
            n_taxel = tac.shape[1]
            if taxel_positions is None:
                if n_taxel != DEFAULT_TAXEL_POSITIONS_MM.shape[0]:
                    raise ValueError(
                        f"taxel_positions: expected an array of shape ({n_taxel}, 2) (mm); "
                        f"the default layout has {DEFAULT_TAXEL_POSITIONS_MM.shape[0]} taxels"
                    )
                taxels = np.array(DEFAULT_TAXEL_POSITIONS_MM)
            else:
                taxels = np.asarray(taxel_positions, dtype=np.float64)
                if taxels.shape != (n_taxel, 2):
                    raise ValueError(
                        f"taxel_positions: expected shape ({n_taxel}, 2) (mm), got {taxels.shape}"
                    )
                if not np.all(np.isfinite(taxels)):
                    raise ValueError("taxel_positions: expected finite positions (mm)")

        defaults = SWEEP_DEFAULTS[direction]
        start = metadata.get("commanded_start_mm")
        if start is None:
            i0 = int(np.argmax(np.isfinite(xs) & np.isfinite(ys)))
            start = (xs[i0], ys[i0])
        start = np.asarray(start, dtype=np.float64)
        if start.shape != (2,) or not np.all(np.isfinite(start)):
            raise ValueError(
                f"commanded_start_mm: expected a finite (x, y) pair (mm), got {start.tolist()}"
            )
        commanded = {}
        for name in ("commanded_length_mm", "commanded_speed_mm_per_s",
                     "commanded_indentation_mm"):
            v = _scalar(name, metadata.get(name, defaults[name]))
            if name != "commanded_indentation_mm" and not v > 0:
                raise ValueError(f"{name}: expected a positive value, got {v}")
            commanded[name] = np.asarray(v)
        tissue_id = metadata.get("tissue_id", "")
        if not isinstance(tissue_id, str):
            raise ValueError(f"tissue_id: expected a str, got {type(tissue_id).__name__}")
        full_scale = _scalar("tactile_full_scale",
                             metadata.get("tactile_full_scale", DEFAULT_TACTILE_FULL_SCALE))
        if not full_scale > 0:
            raise ValueError(f"tactile_full_scale: expected a positive value, got {full_scale}")
        extra = _extra(metadata.get("extra"))
        return cls(
            force_time=ft,
            force=f,
            indentation=ind,
            position_time=pt,
            x=xs,
            y=ys,
            tactile_time=tt,
            tactile=tac,
            taxel_positions=taxels,
            stiffness=np.asarray(k),
            commanded_start_mm=start,
            direction=direction,
            tissue_id=tissue_id,
            tactile_full_scale=full_scale,
            extra=extra,
            **commanded,
            **rates,
        )

    # ----------------------------------------------------------------- conveniences
    @property
    def has_tactile(self) -> bool:
        """Whether the recording carries tactile frames."""
        return self.tactile is not None

    @property
    def n_taxel(self) -> int:
        """Number of taxels (0 without tactile data)."""
        return 0 if self.tactile is None else int(np.shape(self.tactile)[-1])

    @property
    def duration_s(self) -> float:
        """Span of the force stream (s)."""
        t = np.asarray(self.force_time)
        return float(t[..., -1].max() - t[..., 0].min())

    def metadata(self) -> dict[str, Any]:
        """The metadata as keyword arguments of :meth:`from_arrays` (JSON-friendly)."""
        return {
            "commanded_start_mm": [float(v) for v in np.asarray(self.commanded_start_mm)],
            "commanded_length_mm": float(self.commanded_length_mm),
            "commanded_speed_mm_per_s": float(self.commanded_speed_mm_per_s),
            "commanded_indentation_mm": float(self.commanded_indentation_mm),
            "tissue_id": self.tissue_id,
            "force_rate_hz": self.force_rate_hz,
            "position_rate_hz": self.position_rate_hz,
            "tactile_rate_hz": self.tactile_rate_hz,
            "tactile_full_scale": self.tactile_full_scale,
            "extra": dict(self.extra),
        }

    def arrays(self) -> dict[str, np.ndarray | None]:
        """The streams as keyword arguments of :meth:`from_arrays`."""
        return {
            "force_time": self.force_time,
            "force": self.force,
            "indentation": self.indentation,
            "position_time": self.position_time,
            "x": self.x,
            "y": self.y,
            "tactile_time": self.tactile_time,
            "tactile": self.tactile,
            "taxel_positions": self.taxel_positions,
        }

    def __eq__(self, other) -> bool:
        if not isinstance(other, SweepRecording):
            return NotImplemented
        for name in _STATIC_FIELDS:
            if getattr(self, name) != getattr(other, name):
                return False
        for name in _ARRAY_FIELDS:
            a, b = getattr(self, name), getattr(other, name)
            if (a is None) != (b is None):
                return False
            if a is not None and not np.array_equal(np.asarray(a), np.asarray(b),
                                                     equal_nan=True):
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


jax.tree_util.register_dataclass(
    SweepRecording, data_fields=list(_ARRAY_FIELDS), meta_fields=list(_STATIC_FIELDS)
)


# ------------------------------------------------------------------------ validation
def _scalar(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {v}")
    return v


def _times(name: str, t, rate_hz: float) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array of timestamps (s), got shape {t.shape}")
    if t.size < 2:
        raise ValueError(f"{name}: expected at least 2 timestamps, got {t.size}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name}: expected finite timestamps (s), found NaN or inf")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise ValueError(
            f"{name}: expected strictly increasing timestamps (s), but t[{i + 1}] = "
            f"{t[i + 1]} <= t[{i}] = {t[i]}"
        )
    span = float(t[-1] - t[0])
    if span < MIN_DURATION_S:
        raise ValueError(
            f"{name}: expected a recording of at least {MIN_DURATION_S} s, got {span:.4g} s "
            f"(sweep too short)"
        )
    measured = (t.size - 1) / span
    if abs(measured - rate_hz) > RATE_TOLERANCE * rate_hz:
        raise ValueError(
            f"{name}: expected a sampling rate of {rate_hz:g} Hz (within "
            f"{RATE_TOLERANCE:.0%}), measured {measured:.6g} Hz (wrong rate)"
        )
    return t


def _values(name: str, v, shape, time_name: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.shape != tuple(shape):
        raise ValueError(
            f"{name}: expected shape {tuple(shape)} to match {time_name}, got {v.shape}"
        )
    if np.any(np.isinf(v)):
        raise ValueError(f"{name}: expected finite values, found inf")
    nan = np.isnan(v)
    if nan.any():
        frac = float(nan.mean())
        if frac > MAX_NAN_FRACTION:
            raise ValueError(
                f"{name}: expected at most {MAX_NAN_FRACTION:.0%} missing (NaN) samples, "
                f"found {frac:.2%}"
            )
        if nan.all(axis=0).any() if v.ndim > 1 else nan.all():
            raise ValueError(f"{name}: expected finite values, found an all-NaN stream")
    return v


def _check_overlap(name: str, t: np.ndarray, t_force: np.ndarray) -> None:
    overlap = min(t[-1], t_force[-1]) - max(t[0], t_force[0])
    if overlap < MIN_DURATION_S:
        raise ValueError(
            f"{name}: expected to overlap force_time by at least {MIN_DURATION_S} s on the "
            f"common clock, overlap is {overlap:.4g} s"
        )


def _extra(extra) -> tuple[tuple[str, Any], ...]:
    if extra is None:
        return ()
    if not isinstance(extra, Mapping):
        raise ValueError(f"extra: expected a mapping of str to scalars, got {type(extra)}")
    out = []
    for key, value in extra.items():
        if not isinstance(key, str) or not key.isidentifier():
            raise ValueError(f"extra: expected identifier keys, got {key!r}")
        if isinstance(value, np.generic):
            value = value.item()
        if not isinstance(value, str | int | float | bool):
            raise ValueError(
                f"extra[{key!r}]: expected a str, int, float or bool, got {type(value).__name__}"
            )
        out.append((key, value))
    return tuple(sorted(out))


# -------------------------------------------------------------------------- batching
def stack_recordings(recordings: Sequence[SweepRecording]) -> SweepRecording:
    """Stack equal-length recordings along a new leading axis (for ``jax.vmap``).

    Args:
        recordings: recordings with the same stream lengths, direction, declared rates,
            tactile full scale, tissue id and extra attributes.

    Returns:
        A SweepRecording whose leaves have a leading batch axis (n_sweeps, ...).

    Raises:
        ValueError: naming the field that differs between recordings.
    """
    recs = list(recordings)
    if not recs:
        raise ValueError("recordings: expected at least one SweepRecording, got none")
    first = recs[0]
    for i, r in enumerate(recs[1:], start=1):
        for name in _STATIC_FIELDS:
            if getattr(r, name) != getattr(first, name):
                raise ValueError(
                    f"recordings[{i}].{name}: expected {getattr(first, name)!r} like "
                    f"recordings[0], got {getattr(r, name)!r}"
                )
        for name in _ARRAY_FIELDS:
            a, b = getattr(first, name), getattr(r, name)
            if (a is None) != (b is None) or (a is not None and np.shape(a) != np.shape(b)):
                raise ValueError(
                    f"recordings[{i}].{name}: expected shape "
                    f"{None if a is None else np.shape(a)} like recordings[0], got "
                    f"{None if b is None else np.shape(b)}"
                )
    return jax.tree_util.tree_map(lambda *xs: np.stack(xs), *recs)


# ------------------------------------------------------------------------------ netCDF
def to_xarray(rec: SweepRecording):
    """The recording as an ``xarray.Dataset`` (the netCDF layout of this module)."""
    import xarray as xr

    if np.ndim(rec.force_time) != 1:
        raise ValueError("rec: expected a single recording, got a stacked batch")
    data_vars = {
        "force_time_s": ("force_sample", rec.force_time, {"units": "s"}),
        "force_n": ("force_sample", rec.force, {"units": "N"}),
        "position_time_s": ("position_sample", rec.position_time, {"units": "s"}),
        "x_mm": ("position_sample", rec.x, {"units": "mm"}),
        "y_mm": ("position_sample", rec.y, {"units": "mm"}),
    }
    if rec.indentation is not None:
        data_vars["indentation_mm"] = ("force_sample", rec.indentation, {"units": "mm"})
    if rec.tactile is not None:
        data_vars["tactile_time_s"] = ("tactile_frame", rec.tactile_time, {"units": "s"})
        data_vars["tactile"] = (("tactile_frame", "taxel"), rec.tactile,
                                {"units": "tactile units"})
        data_vars["taxel_x_mm"] = ("taxel", rec.taxel_positions[:, 0], {"units": "mm"})
        data_vars["taxel_y_mm"] = ("taxel", rec.taxel_positions[:, 1], {"units": "mm"})
    attrs = {
        "schema": RECORDING_SCHEMA,
        "schema_version": RECORDING_SCHEMA_VERSION,
        "direction": rec.direction,
        "stiffness_nm_per_rad": float(rec.stiffness),
        "commanded_start_x_mm": float(rec.commanded_start_mm[0]),
        "commanded_start_y_mm": float(rec.commanded_start_mm[1]),
        "commanded_length_mm": float(rec.commanded_length_mm),
        "commanded_speed_mm_per_s": float(rec.commanded_speed_mm_per_s),
        "commanded_indentation_mm": float(rec.commanded_indentation_mm),
        "tissue_id": rec.tissue_id,
        "force_rate_hz": rec.force_rate_hz,
        "position_rate_hz": rec.position_rate_hz,
        "tactile_rate_hz": rec.tactile_rate_hz,
        "tactile_full_scale": rec.tactile_full_scale,
    }
    for key, value in rec.extra:
        attrs[f"extra_{key}"] = int(value) if isinstance(value, bool) else value
    attrs["extra_bool_keys"] = ",".join(k for k, v in rec.extra if isinstance(v, bool))
    return xr.Dataset(data_vars=data_vars, attrs=attrs)


def from_xarray(ds) -> SweepRecording:
    """Build a recording from a Dataset in this module's netCDF layout (validated)."""
    attrs = dict(ds.attrs)
    _check_schema(attrs.get("schema"), attrs.get("schema_version"))
    missing = [a for a in NETCDF_ATTRS if a not in attrs]
    if missing:
        raise ValueError(f"attrs: expected attributes {missing} in a {RECORDING_SCHEMA} file")
    bool_keys = {k for k in str(attrs.get("extra_bool_keys", "")).split(",") if k}
    extra = {}
    for key, value in attrs.items():
        if key.startswith("extra_") and key != "extra_bool_keys":
            name = key[len("extra_"):]
            value = value.item() if isinstance(value, np.generic) else value
            extra[name] = bool(value) if name in bool_keys else value

    def var(name):
        return None if name not in ds else np.asarray(ds[name].values)

    taxels = None
    if "taxel_x_mm" in ds:
        taxels = np.stack([var("taxel_x_mm"), var("taxel_y_mm")], axis=1)
    return SweepRecording.from_arrays(
        direction=str(attrs["direction"]),
        stiffness=float(attrs["stiffness_nm_per_rad"]),
        force_time=var("force_time_s"),
        force=var("force_n"),
        indentation=var("indentation_mm"),
        position_time=var("position_time_s"),
        x=var("x_mm"),
        y=var("y_mm"),
        tactile_time=var("tactile_time_s"),
        tactile=var("tactile"),
        taxel_positions=taxels,
        commanded_start_mm=(float(attrs["commanded_start_x_mm"]),
                            float(attrs["commanded_start_y_mm"])),
        commanded_length_mm=float(attrs["commanded_length_mm"]),
        commanded_speed_mm_per_s=float(attrs["commanded_speed_mm_per_s"]),
        commanded_indentation_mm=float(attrs["commanded_indentation_mm"]),
        tissue_id=str(attrs["tissue_id"]),
        force_rate_hz=float(attrs["force_rate_hz"]),
        position_rate_hz=float(attrs["position_rate_hz"]),
        tactile_rate_hz=float(attrs["tactile_rate_hz"]),
        tactile_full_scale=float(attrs["tactile_full_scale"]),
        extra=extra,
    )


def _check_schema(schema, version) -> None:
    if schema != RECORDING_SCHEMA:
        raise ValueError(f"schema: expected {RECORDING_SCHEMA!r}, got {schema!r}")
    try:
        v = int(version)
    except (TypeError, ValueError):
        v = None
    if v != RECORDING_SCHEMA_VERSION:
        raise ValueError(
            f"schema_version: expected {RECORDING_SCHEMA_VERSION}, got {version!r}"
        )


def save_netcdf(rec: SweepRecording, path: str | os.PathLike) -> None:
    """Write a recording as netCDF-4 (engine h5netcdf), atomically."""
    tmp = Path(path).with_suffix(Path(path).suffix + ".tmp")
    to_xarray(rec).to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, path)


def load_netcdf(path: str | os.PathLike) -> SweepRecording:
    """Read a recording written by :func:`save_netcdf` (validated on load)."""
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf") as ds:
        ds.load()
        return from_xarray(ds)


# ------------------------------------------------------------------------------- NumPy
_NPZ_VARS = ("force_time", "force", "indentation", "position_time", "x", "y",
             "tactile_time", "tactile", "taxel_positions")


def save_npz(rec: SweepRecording, path: str | os.PathLike) -> None:
    """Write a recording as ``.npz``: arrays named like from_arrays + ``metadata_json``."""
    if np.ndim(rec.force_time) != 1:
        raise ValueError("rec: expected a single recording, got a stacked batch")
    meta = {"schema": RECORDING_SCHEMA, "schema_version": RECORDING_SCHEMA_VERSION,
            "direction": rec.direction, "stiffness_nm_per_rad": float(rec.stiffness),
            **rec.metadata()}
    arrays = {k: np.asarray(v) for k, v in rec.arrays().items() if v is not None}
    with open(path, "wb") as fh:
        np.savez(fh, metadata_json=np.asarray(json.dumps(meta)), **arrays)


def load_npz(path: str | os.PathLike) -> SweepRecording:
    """Read a recording written by :func:`save_npz` (no pickle; validated on load)."""
    with np.load(path, allow_pickle=False) as z:
        if "metadata_json" not in z:
            raise ValueError("metadata_json: expected a JSON metadata entry in the .npz file")
        meta = json.loads(str(z["metadata_json"]))
        arrays = {k: (np.asarray(z[k]) if k in z else None) for k in _NPZ_VARS}
    return _from_meta(meta, arrays)


def _from_meta(meta: dict, arrays: dict) -> SweepRecording:
    meta = dict(meta)
    _check_schema(meta.pop("schema", None), meta.pop("schema_version", None))
    for key in ("direction", "stiffness_nm_per_rad"):
        if key not in meta:
            raise ValueError(f"metadata.{key}: expected in the metadata, missing")
    direction = meta.pop("direction")
    stiffness = meta.pop("stiffness_nm_per_rad")
    return SweepRecording.from_arrays(direction=direction, stiffness=stiffness, **arrays,
                                      **meta)


# --------------------------------------------------------------------------------- CSV
def save_csv_dir(rec: SweepRecording, directory: str | os.PathLike) -> None:
    """Write a recording as a CSV directory (the lab layout in this module's docstring)."""
    if np.ndim(rec.force_time) != 1:
        raise ValueError("rec: expected a single recording, got a stacked batch")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    cols, header = [rec.force_time, rec.force], "time_s,force_n"
    if rec.indentation is not None:
        cols.append(rec.indentation)
        header += ",indentation_mm"
    _write_csv(d / "force.csv", header, np.stack(cols, axis=1))
    _write_csv(d / "position.csv", "time_s,x_mm,y_mm",
               np.stack([rec.position_time, rec.x, rec.y], axis=1))
    if rec.tactile is not None:
        n = rec.tactile.shape[1]
        _write_csv(d / "tactile.csv", "time_s," + ",".join(f"taxel_{i}" for i in range(n)),
                   np.concatenate([rec.tactile_time[:, None], rec.tactile], axis=1))
        _write_csv(d / "taxels.csv", "x_mm,y_mm", rec.taxel_positions)
    meta = {"schema": RECORDING_SCHEMA, "schema_version": RECORDING_SCHEMA_VERSION,
            "direction": rec.direction, "stiffness_nm_per_rad": float(rec.stiffness),
            **rec.metadata()}
    (d / "metadata.json").write_text(json.dumps(meta, indent=1))


def _write_csv(path: Path, header: str, table: np.ndarray) -> None:
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.17g")


def _read_csv(path: Path, expected: list[str] | None) -> tuple[list[str], np.ndarray]:
    with open(path) as fh:
        header = [h.strip() for h in fh.readline().strip().split(",")]
    if expected is not None and header != expected:
        raise ValueError(f"{path.name}: expected header {','.join(expected)}, got "
                         f"{','.join(header)}")
    table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=np.float64)
    if table.shape[1] != len(header):
        raise ValueError(f"{path.name}: expected {len(header)} columns, got {table.shape[1]}")
    return header, table


def load_csv_dir(directory: str | os.PathLike) -> SweepRecording:
    """Read a CSV directory (see the module docstring for the layout); validated."""
    d = Path(directory)
    meta_path = d / "metadata.json"
    if not meta_path.exists():
        raise ValueError(f"metadata.json: expected in {d.name}/, missing")
    meta = json.loads(meta_path.read_text())
    fh, force = _read_csv(d / "force.csv", None)
    if fh[:2] != ["time_s", "force_n"] or fh[2:] not in ([], ["indentation_mm"]):
        raise ValueError(f"force.csv: expected header time_s,force_n[,indentation_mm], got "
                         f"{','.join(fh)}")
    _, pos = _read_csv(d / "position.csv", ["time_s", "x_mm", "y_mm"])
    arrays: dict[str, Any] = {
        "force_time": force[:, 0], "force": force[:, 1],
        "indentation": force[:, 2] if force.shape[1] == 3 else None,
        "position_time": pos[:, 0], "x": pos[:, 1], "y": pos[:, 2],
        "tactile_time": None, "tactile": None, "taxel_positions": None,
    }
    if (d / "tactile.csv").exists():
        th, tac = _read_csv(d / "tactile.csv", None)
        expected = ["time_s"] + [f"taxel_{i}" for i in range(len(th) - 1)]
        if th != expected or len(th) < 2:
            raise ValueError(f"tactile.csv: expected header {','.join(expected)}, got "
                             f"{','.join(th)}")
        arrays["tactile_time"], arrays["tactile"] = tac[:, 0], tac[:, 1:]
        if (d / "taxels.csv").exists():
            arrays["taxel_positions"] = _read_csv(d / "taxels.csv", ["x_mm", "y_mm"])[1]
    return _from_meta(meta, arrays)
