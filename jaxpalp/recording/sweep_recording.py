"""The sweep recording type: :class:`SweepRecording` (a JAX PyTree) and its stacking.

A sweep (paper, "Sweeping directions" and Fig. 4) carries three streams on one clock:

* normal force (N) and, optionally, indentation (mm) at 10 kHz (ATI Nano25 F/T sensor);
* the probe's x and y position (mm) at 50 Hz;
* optionally, tactile taxel pressures at 20 Hz, shaped (n_frames, n_taxel) (CySkin).

Each stream has its own timestamps (s). Metadata: the sweep direction, the probe
stiffness (Nm/rad), the commanded start (x, y) (mm), length (mm), speed (mm/s) and
indentation (mm), a tissue / phantom id, the declared sampling rates (Hz), the tactile full
scale (in tactile units; readings at or above it are saturated) and the taxel layout in
the probe frame (mm).

Validation happens once, in :meth:`SweepRecording.from_arrays` (the phases are in
:mod:`jaxpalp.recording.validation`); a failure raises ``ValueError`` naming the field and
the expected value.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from ..grid import check_direction
from .constants import ARRAY_FIELDS, STATIC_FIELDS
from .validation import (
    check_commanded,
    check_descriptive,
    check_force_and_position,
    check_metadata_keys,
    check_stiffness,
    check_tactile,
    declared_rates,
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
        check_metadata_keys(metadata)
        check_direction(direction)
        k = check_stiffness(stiffness)
        rates = declared_rates(metadata)
        streams = check_force_and_position(force_time, force, indentation, position_time,
                                           x, y, rates)
        tactile_fields = check_tactile(tactile_time, tactile, taxel_positions,
                                       streams["force_time"], rates["tactile_rate_hz"])
        commanded = check_commanded(direction, metadata, streams["x"], streams["y"])
        return cls(
            **streams,
            **tactile_fields,
            stiffness=np.asarray(k),
            direction=direction,
            **commanded,
            **rates,
            **check_descriptive(metadata),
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
        for name in STATIC_FIELDS:
            if getattr(self, name) != getattr(other, name):
                return False
        for name in ARRAY_FIELDS:
            a, b = getattr(self, name), getattr(other, name)
            if (a is None) != (b is None):
                return False
            if a is not None and not np.array_equal(np.asarray(a), np.asarray(b),
                                                     equal_nan=True):
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


jax.tree_util.register_dataclass(
    SweepRecording, data_fields=list(ARRAY_FIELDS), meta_fields=list(STATIC_FIELDS)
)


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
        for name in STATIC_FIELDS:
            if getattr(r, name) != getattr(first, name):
                raise ValueError(
                    f"recordings[{i}].{name}: expected {getattr(first, name)!r} like "
                    f"recordings[0], got {getattr(r, name)!r}"
                )
        for name in ARRAY_FIELDS:
            a, b = getattr(first, name), getattr(r, name)
            if (a is None) != (b is None) or (a is not None and np.shape(a) != np.shape(b)):
                raise ValueError(
                    f"recordings[{i}].{name}: expected shape "
                    f"{None if a is None else np.shape(a)} like recordings[0], got "
                    f"{None if b is None else np.shape(b)}"
                )
    return jax.tree_util.tree_map(lambda *xs: np.stack(xs), *recs)
