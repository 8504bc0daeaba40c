"""The offset of a longitudinal sweep's peak from the nodule along the sweep, and its
document in a likelihood model's ``fit_info``.

A longitudinal sweep locates the nodule at the probe's x at the force peak. The peak comes
after the tip has passed over the nodule, by an amount that grows with the joint's
stiffness and changes with depth (measured in the simulator: 0.2-0.8 mm, sd 0.1 mm between
lines; docs/evaluation.md, "Position"). A campaign whose sweeps' nodule positions are known
(``nodule_x_mm``: the simulator's, or a phantom map's on a rig) calibrates it: the mean of
x_n - x_nodule per (condition, stiffness) (``fitting.position.fit_campaign_position``). On
the controller's grid the offset is linear in depth between the conditions and in
stiffness between the levels (constant beyond); the controller subtracts its expectation
under the posterior P(d) from each longitudinal sweep's x
(``jaxpalp.Controller(x_offset=...)``).

A lateral sweep's tactile x has a bias of its own that depends on where under the palm the
nodule lies (:mod:`jaxpalp.signal.tactile_correction`); the same campaign's lateral
sweeps calibrate it, as the mean x_n - x_nodule at each lateral shift, at the shift's mean
tactile offset u (the optional ``tactile_*`` fields); :meth:`PositionFit.tactile_correction`
is what the signal pipeline takes (``SignalParams.tactile_x_correction``).

Document: schema ``jaxpalp.position_offset`` v1 (docs/formats.md), in
``fit_info["position"]`` (:func:`position_fit_of`, :func:`with_position_fit`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .fit_info import block_of, check_axes, read_document, with_block

SCHEMA = "jaxpalp.position_offset"
SCHEMA_VERSION = 1
#: Where a likelihood model keeps its position offset (``fit_info``).
FIT_INFO_KEY = "position"


@dataclass(frozen=True)
class PositionFit:
    """The longitudinal peak's x offset (module docstring).

    Attributes:
        depths_mm: the nodule conditions' depths (mm), increasing, (n_conditions,).
        stiffnesses: the levels (Nm/rad), increasing, (n_stiffness,).
        x_offset_mm: mean x_n - x_nodule per (condition, stiffness) (mm).
        x_sd_mm: its sd over the campaign's sweeps, same shape.
        meta: provenance (sweeps used).
        tactile_u_mm: the lateral tactile bias curve's knots, the mean tactile offset u
            (x_n - probe x, mm) at each lateral shift, increasing; None without one.
        tactile_error_mm: the mean x_n - x_nodule (mm) at each knot.
        tactile_sd_mm: its sd over the sweeps at that shift.
    """

    depths_mm: np.ndarray
    stiffnesses: np.ndarray
    x_offset_mm: np.ndarray
    x_sd_mm: np.ndarray
    meta: dict = field(default_factory=dict)
    tactile_u_mm: np.ndarray | None = None
    tactile_error_mm: np.ndarray | None = None
    tactile_sd_mm: np.ndarray | None = None

    def __post_init__(self):
        d, k = check_axes("PositionFit", self.depths_mm, self.stiffnesses)
        for name in ("x_offset_mm", "x_sd_mm"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (d.size, k.size) or not np.all(np.isfinite(v)):
                raise ValueError(f"PositionFit.{name}: expected finite values of shape "
                                 f"{(d.size, k.size)} (condition, stiffness), got {v.shape}")
        tac = (self.tactile_u_mm, self.tactile_error_mm, self.tactile_sd_mm)
        if any(v is not None for v in tac):
            if any(v is None for v in tac):
                raise ValueError("PositionFit.tactile_*: expected the knots, errors and sds "
                                 "together, or none of them")
            from jaxpalp.signal import check_tactile_correction

            u, e, sd = (np.asarray(v, float) for v in tac)
            check_tactile_correction((u, e))
            if sd.shape != u.shape or not np.all(np.isfinite(sd)):
                raise ValueError(f"PositionFit.tactile_sd_mm: expected {u.size} finite values, "
                                 f"got {sd.tolist()}")

    def tactile_correction(self) -> tuple:
        """``SignalParams.tactile_x_correction`` of the lateral bias curve, () without one."""
        if self.tactile_u_mm is None:
            return ()
        from jaxpalp.signal import tactile_correction

        return tactile_correction(self.tactile_u_mm, self.tactile_error_mm)

    def offset_on(self, depths_mm, stiffnesses) -> np.ndarray:
        """The offset per (stiffness, depth) of a grid (mm), (n_K, n_depth)."""
        d = np.asarray(self.depths_mm, float)
        ks = np.asarray(self.stiffnesses, float)
        v = np.asarray(self.x_offset_mm, float)
        q_d = np.asarray(depths_mm, float)
        per_k = np.stack([np.interp(q_d, d, v[:, j]) for j in range(ks.size)], 0)  # (K, d)
        q_k = np.asarray(stiffnesses, float)
        return np.stack([np.interp(q_k, ks, per_k[:, i]) for i in range(q_d.size)], 1)


def position_fit_to_dict(fit: PositionFit) -> dict:
    """The JSON document of a :class:`PositionFit`."""
    return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION,
            "depths_mm": [float(v) for v in fit.depths_mm],
            "stiffnesses_nm_per_rad": [float(v) for v in fit.stiffnesses],
            "x_offset_mm": np.asarray(fit.x_offset_mm, float).tolist(),
            "x_sd_mm": np.asarray(fit.x_sd_mm, float).tolist(), "meta": fit.meta,
            **({} if fit.tactile_u_mm is None else {
                name: np.asarray(getattr(fit, name), float).tolist()
                for name in ("tactile_u_mm", "tactile_error_mm", "tactile_sd_mm")})}


def position_fit_from_dict(doc, where: str = "position offset") -> PositionFit:
    """The :class:`PositionFit` of a :func:`position_fit_to_dict` document.

    Raises:
        ValueError: naming ``where`` and the field, for another schema or version or a
            missing / malformed field.
    """
    def build(doc):
        return PositionFit(np.asarray(doc["depths_mm"], float),
                           np.asarray(doc["stiffnesses_nm_per_rad"], float),
                           np.asarray(doc["x_offset_mm"], float),
                           np.asarray(doc["x_sd_mm"], float), dict(doc.get("meta", {})),
                           *(None if doc.get(name) is None else np.asarray(doc[name], float)
                             for name in ("tactile_u_mm", "tactile_error_mm",
                                          "tactile_sd_mm")))

    return read_document(doc, SCHEMA, SCHEMA_VERSION, where, build)


def position_fit_of(model, where: str = "model") -> PositionFit | None:
    """The position offset a likelihood model carries in its ``fit_info``, or None."""
    return block_of(model, FIT_INFO_KEY, position_fit_from_dict, where)


def with_position_fit(model, fit: PositionFit | None, how: str = ""):
    """The model with ``fit`` as its position offset (None: none), ``how`` recorded in the
    block's ``meta.provenance``."""
    return with_block(model, FIT_INFO_KEY, None if fit is None else position_fit_to_dict(fit),
                      how)
