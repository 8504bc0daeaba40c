"""The checks :meth:`SweepRecording.from_arrays` makes, one phase per function.

Each phase takes the raw arguments and returns the validated fields (float64 numpy
arrays, Python floats) or raises ``ValueError`` naming the field and the expected value:
timestamps finite and strictly increasing, each stream's mean sampling rate within
:data:`RATE_TOLERANCE` of its declared rate, values finite except isolated missing
samples (NaN, at most :data:`MAX_NAN_FRACTION` of a stream; kept as NaN), every stream at
least :data:`MIN_DURATION_S` long and overlapping the force stream, stiffness in the
probe's range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..grid import PROBE_STIFFNESS_RANGE
from .constants import (
    DEFAULT_TACTILE_FULL_SCALE,
    DEFAULT_TAXEL_POSITIONS_MM,
    FORCE_RATE_HZ,
    MAX_NAN_FRACTION,
    METADATA_KEYS,
    MIN_DURATION_S,
    POSITION_RATE_HZ,
    RATE_TOLERANCE,
    SWEEP_DEFAULTS,
    TACTILE_RATE_HZ,
)


# ------------------------------------------------------------------ the phases
def check_metadata_keys(metadata: Mapping[str, Any]) -> None:
    """Refuse keyword arguments of ``from_arrays`` that are not :data:`METADATA_KEYS`."""
    unknown = sorted(set(metadata) - set(METADATA_KEYS))
    if unknown:
        raise ValueError(
            f"SweepRecording.from_arrays: unknown metadata {unknown}; expected keys "
            f"among {list(METADATA_KEYS)} (put anything else in extra={{...}})"
        )


def check_stiffness(stiffness) -> float:
    """The probe stiffness (Nm/rad), a finite number in ``PROBE_STIFFNESS_RANGE``."""
    k = _scalar("stiffness", stiffness)
    lo, hi = PROBE_STIFFNESS_RANGE
    if not (lo - 1e-9 <= k <= hi + 1e-9):
        raise ValueError(
            f"stiffness: expected a stiffness in the probe's range [{lo}, {hi}] Nm/rad, "
            f"got {k}"
        )
    return k


def declared_rates(metadata: Mapping[str, Any]) -> dict[str, float]:
    """The declared sampling rates (Hz), each positive; the rig's rates by default."""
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
    return rates


def check_force_and_position(force_time, force, indentation, position_time, x, y,
                             rates: Mapping[str, float]) -> dict[str, np.ndarray | None]:
    """The force stream (with its optional indentation) and the position stream.

    Returns:
        {"force_time", "force", "indentation" (or None), "position_time", "x", "y"}.
    """
    ft = _times("force_time", force_time, rates["force_rate_hz"])
    f = _values("force", force, ft.shape, "force_time")
    ind = None
    if indentation is not None:
        ind = _values("indentation", indentation, ft.shape, "force_time")
    pt = _times("position_time", position_time, rates["position_rate_hz"])
    xs = _values("x", x, pt.shape, "position_time")
    ys = _values("y", y, pt.shape, "position_time")
    _check_overlap("position_time", pt, ft)
    return {"force_time": ft, "force": f, "indentation": ind, "position_time": pt,
            "x": xs, "y": ys}


def check_tactile(tactile_time, tactile, taxel_positions, force_time: np.ndarray,
                  rate_hz: float) -> dict[str, np.ndarray | None]:
    """The optional tactile stream and its taxel layout (mm).

    Without ``taxel_positions``, a 7-taxel stream gets :data:`DEFAULT_TAXEL_POSITIONS_MM`.

    Returns:
        {"tactile_time", "tactile", "taxel_positions"}, all None without tactile data.
    """
    if tactile is None:
        if tactile_time is not None:
            raise ValueError("tactile: expected an array with tactile_time, got None")
        if taxel_positions is not None:
            raise ValueError("taxel_positions: expected None without tactile data")
        return {"tactile_time": None, "tactile": None, "taxel_positions": None}
    if tactile_time is None:
        raise ValueError("tactile_time: expected timestamps (s) with tactile, got None")
    tt = _times("tactile_time", tactile_time, rate_hz)
    tac_raw = np.asarray(tactile, dtype=np.float64)
    if tac_raw.ndim != 2 or tac_raw.shape[0] != tt.shape[0] or tac_raw.shape[1] < 1:
        raise ValueError(
            f"tactile: expected shape (n_frames={tt.shape[0]}, n_taxel), got {tac_raw.shape}"
        )
    tac = _values("tactile", tac_raw, tac_raw.shape, "tactile_time")
    _check_overlap("tactile_time", tt, force_time)
    return {"tactile_time": tt, "tactile": tac,
            "taxel_positions": _taxel_layout(taxel_positions, tac.shape[1])}


def check_commanded(direction: str, metadata: Mapping[str, Any], x: np.ndarray,
                    y: np.ndarray) -> dict[str, np.ndarray]:
    """The commanded start (x, y) (mm), length (mm), speed (mm/s) and indentation (mm).

    The start defaults to the first finite position sample, the rest to
    :data:`SWEEP_DEFAULTS` of the direction.
    """
    start = metadata.get("commanded_start_mm")
    if start is None:
        i0 = int(np.argmax(np.isfinite(x) & np.isfinite(y)))
        start = (x[i0], y[i0])
    start = np.asarray(start, dtype=np.float64)
    if start.shape != (2,) or not np.all(np.isfinite(start)):
        raise ValueError(
            f"commanded_start_mm: expected a finite (x, y) pair (mm), got {start.tolist()}"
        )
    commanded = {"commanded_start_mm": start}
    defaults = SWEEP_DEFAULTS[direction]
    for name in ("commanded_length_mm", "commanded_speed_mm_per_s",
                 "commanded_indentation_mm"):
        v = _scalar(name, metadata.get(name, defaults[name]))
        if name != "commanded_indentation_mm" and not v > 0:
            raise ValueError(f"{name}: expected a positive value, got {v}")
        commanded[name] = np.asarray(v)
    return commanded


def check_descriptive(metadata: Mapping[str, Any]) -> dict[str, Any]:
    """The tissue id, the tactile full scale (tactile units) and the extra attributes."""
    tissue_id = metadata.get("tissue_id", "")
    if not isinstance(tissue_id, str):
        raise ValueError(f"tissue_id: expected a str, got {type(tissue_id).__name__}")
    full_scale = _scalar("tactile_full_scale",
                         metadata.get("tactile_full_scale", DEFAULT_TACTILE_FULL_SCALE))
    if not full_scale > 0:
        raise ValueError(f"tactile_full_scale: expected a positive value, got {full_scale}")
    return {"tissue_id": tissue_id, "tactile_full_scale": full_scale,
            "extra": _extra(metadata.get("extra"))}


# ------------------------------------------------------------------- the checks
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


def _taxel_layout(taxel_positions, n_taxel: int) -> np.ndarray:
    if taxel_positions is None:
        if n_taxel != DEFAULT_TAXEL_POSITIONS_MM.shape[0]:
            raise ValueError(
                f"taxel_positions: expected an array of shape ({n_taxel}, 2) (mm); "
                f"the default layout has {DEFAULT_TAXEL_POSITIONS_MM.shape[0]} taxels"
            )
        return np.array(DEFAULT_TAXEL_POSITIONS_MM)
    taxels = np.asarray(taxel_positions, dtype=np.float64)
    if taxels.shape != (n_taxel, 2):
        raise ValueError(
            f"taxel_positions: expected shape ({n_taxel}, 2) (mm), got {taxels.shape}"
        )
    if not np.all(np.isfinite(taxels)):
        raise ValueError("taxel_positions: expected finite positions (mm)")
    return taxels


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
