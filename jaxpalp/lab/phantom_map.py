"""Phantom maps: where a phantom's nodules and no-nodule sites are, as a JSON file.

A map is what a lab measures once about its phantom (with calipers, or from the mould) so
that a calibration protocol (:mod:`jaxpalp.lab.calibration_plan`) can place every sweep: the
phantom's extent and thickness, its tissue, its nodules (centre x, y, depth to the top
of the sphere, diameter, optional label), its no-nodule sites and, optionally, the sweep
lines the protocol may use over each of them. The simulator reads the same file
(:func:`to_sim_phantom`), so ``jaxpalp calibrate --rig sim`` and a real rig take one map.

Layout (schema ``jaxpalp.phantom``, schema_version 1; lengths in mm, stage frame)::

    {"schema": "jaxpalp.phantom", "schema_version": 1,
     "name": "...", "tissue": {"id": "...", "description": "..."},
     "origin_mm": [x0, y0], "size_mm": [sx, sy], "thickness_mm": 25.0,
     "nodules": [{"x_mm": .., "y_mm": .., "depth_mm": .., "diameter_mm": 16.0,
                  "label": "d2"}, ...],
     "empty_sites": [{"x_mm": .., "y_mm": .., "label": "none"}, ...],
     "sweep_lines": [{"target": "d2", "direction": "lateral",
                      "through_mm": [x, y]}, ...],
     "simulation": {"surface_seed": 0, "surface_rms_mm": 0.12, ...}}

``origin_mm`` is the phantom's (min x, min y) corner and ``size_mm`` its extent. A
nodule must lie inside the phantom (its whole diameter), no deeper than the thickness
minus its diameter, and overlap no other nodule; an empty site must be inside and clear
of every nodule (``EMPTY_CLEARANCE_MM`` beyond its radius). A sweep line names a target
(a nodule's or an empty site's label) and a direction, and passes through
``through_mm``: a lateral sweep (along +y) is centred on it, its tip edge at its x; a
longitudinal one (along -x) likewise along x. ``simulation`` (optional) holds the
simulator's parameters (``jaxpalp.sim.ecoflex_phantom`` keyword arguments and the
surface's seed and roughness); a real rig ignores it.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from ..grid import DIRECTIONS
from ..io import check_schema
from ..jsonio import read_json

PHANTOM_SCHEMA = "jaxpalp.phantom"
PHANTOM_SCHEMA_VERSION = 1
#: An empty site must be this far (mm) beyond every nodule's radius.
EMPTY_CLEARANCE_MM = 20.0
#: The shipped example map (the simulator's calibration phantom, :func:`default_map`).
DEFAULT_MAP = "phantom_map_v1.json"
#: ``simulation`` keys: the ``ecoflex_phantom`` keyword arguments and the surface's.
SIM_KEYS = ("shear_modulus_kpa", "ogden_alpha", "relaxation_time_s", "energy_factor",
            "friction", "friction_kinetic_ratio", "friction_texture",
            "stribeck_velocity_mm_s", "presliding_mm", "surface_seed", "surface_rms_mm",
            "surface_correlation_mm")
_TOP_KEYS = ("schema", "schema_version", "name", "tissue", "origin_mm", "size_mm",
             "thickness_mm", "nodules", "empty_sites", "sweep_lines", "simulation")


@dataclass(frozen=True)
class Nodule:
    """A rigid spherical nodule: centre (x, y), depth of its top below the surface (mm)."""

    x_mm: float
    y_mm: float
    depth_mm: float
    diameter_mm: float = 16.0
    label: str = ""


@dataclass(frozen=True)
class EmptySite:
    """A site with no nodule under it (the "none" condition)."""

    x_mm: float
    y_mm: float
    label: str = "none"


@dataclass(frozen=True)
class SweepLine:
    """A sweep line over a target (a nodule's or an empty site's label)."""

    target: str
    direction: str
    through_mm: tuple[float, float]


@dataclass(frozen=True)
class PhantomMap:
    """A validated phantom map (see the module docstring). Build it with
    :func:`from_dict`, :func:`load_map` or :func:`default_map`."""

    name: str
    tissue: dict
    origin_mm: tuple[float, float]
    size_mm: tuple[float, float]
    thickness_mm: float
    nodules: tuple[Nodule, ...]
    empty_sites: tuple[EmptySite, ...] = ()
    sweep_lines: tuple[SweepLine, ...] = ()
    simulation: dict = field(default_factory=dict)

    @property
    def tissue_id(self) -> str:
        return str(self.tissue.get("id", ""))

    def targets(self) -> dict[str, tuple[float, float, float]]:
        """{label: (x, y, depth)} of every labelled nodule (depth in mm) and empty site
        (depth NaN)."""
        out = {n.label: (n.x_mm, n.y_mm, n.depth_mm) for n in self.nodules if n.label}
        out.update({s.label: (s.x_mm, s.y_mm, math.nan) for s in self.empty_sites})
        return out

    def lines_for(self, target: str, direction: str) -> list[SweepLine]:
        """The map's sweep lines over ``target`` in ``direction``, in file order."""
        return [ln for ln in self.sweep_lines
                if ln.target == target and ln.direction == direction]

    def contains(self, x_mm: float, y_mm: float, margin_mm: float = 0.0) -> bool:
        """Whether (x, y) lies inside the phantom, ``margin_mm`` from its edges."""
        (x0, y0), (sx, sy) = self.origin_mm, self.size_mm
        return (x0 + margin_mm <= x_mm <= x0 + sx - margin_mm
                and y0 + margin_mm <= y_mm <= y0 + sy - margin_mm)

    def to_dict(self) -> dict:
        """The JSON document (schema header first)."""
        return {
            "schema": PHANTOM_SCHEMA, "schema_version": PHANTOM_SCHEMA_VERSION,
            "name": self.name, "tissue": dict(self.tissue),
            "origin_mm": list(self.origin_mm), "size_mm": list(self.size_mm),
            "thickness_mm": self.thickness_mm,
            "nodules": [{"x_mm": n.x_mm, "y_mm": n.y_mm, "depth_mm": n.depth_mm,
                         "diameter_mm": n.diameter_mm, "label": n.label}
                        for n in self.nodules],
            "empty_sites": [{"x_mm": s.x_mm, "y_mm": s.y_mm, "label": s.label}
                            for s in self.empty_sites],
            "sweep_lines": [{"target": ln.target, "direction": ln.direction,
                             "through_mm": list(ln.through_mm)} for ln in self.sweep_lines],
            "simulation": dict(self.simulation),
        }


# ---------------------------------------------------------------------------------------
# Reading and validation
# ---------------------------------------------------------------------------------------


def _number(where: str, v, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{where}: expected a finite number, got {v!r}")
    if positive and v <= 0:
        raise ValueError(f"{where}: expected a number > 0, got {v!r}")
    if nonneg and v < 0:
        raise ValueError(f"{where}: expected a number >= 0, got {v!r}")
    return float(v)


def _pair(where: str, v, *, positive: bool = False) -> tuple[float, float]:
    if not isinstance(v, list | tuple) or len(v) != 2:
        raise ValueError(f"{where}: expected [x, y] (mm), got {v!r}")
    return (_number(f"{where}[0]", v[0], positive=positive),
            _number(f"{where}[1]", v[1], positive=positive))


def _object(where: str, v, allowed: tuple[str, ...], required: tuple[str, ...]) -> dict:
    if not isinstance(v, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(v).__name__}")
    unknown = sorted(set(v) - set(allowed))
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown key; expected keys from "
                         f"{list(allowed)}")
    for k in required:
        if k not in v:
            raise ValueError(f"{where}.{k}: missing; expected it to be present")
    return v


def _label(where: str, v) -> str:
    if not isinstance(v, str):
        raise ValueError(f"{where}: expected a string, got {v!r}")
    return v


def from_dict(doc: dict, where: str = "phantom") -> PhantomMap:
    """A validated :class:`PhantomMap` from its JSON document.

    Raises:
        ValueError: naming the field (``phantom.nodules[1].depth_mm: ...``), for another
            schema or version, a missing or unknown key, a nodule outside the phantom,
            deeper than its thickness allows or overlapping another, an empty site on a
            nodule, a duplicate label, or a sweep line of an unknown target, direction or
            leaving the phantom.
    """
    check_schema(doc, PHANTOM_SCHEMA, PHANTOM_SCHEMA_VERSION, where, sep=".")
    _object(where, doc, _TOP_KEYS, ("origin_mm", "size_mm", "thickness_mm", "nodules"))
    origin = _pair(f"{where}.origin_mm", doc["origin_mm"])
    size = _pair(f"{where}.size_mm", doc["size_mm"], positive=True)
    thick = _number(f"{where}.thickness_mm", doc["thickness_mm"], positive=True)
    tissue = doc.get("tissue", {})
    if not isinstance(tissue, dict):
        raise ValueError(f"{where}.tissue: expected a JSON object, got {tissue!r}")
    name = _label(f"{where}.name", doc.get("name", ""))
    nodules = _nodules(where, doc["nodules"], origin, size, thick)
    empties = _empty_sites(where, doc.get("empty_sites", []), nodules, origin, size)
    labels = [n.label for n in nodules if n.label] + [s.label for s in empties]
    dup = sorted({lb for lb in labels if labels.count(lb) > 1})
    if dup:
        raise ValueError(f"{where}: label {dup[0]!r} names more than one nodule or site; "
                         "expected unique labels")
    m = PhantomMap(name, dict(tissue), origin, size, thick, nodules, empties, (),
                   _simulation(where, doc.get("simulation", {})))
    lines = _sweep_lines(where, doc.get("sweep_lines", []), m)
    return PhantomMap(name, dict(tissue), origin, size, thick, nodules, empties, lines,
                      m.simulation)


def _nodules(where, items, origin, size, thick) -> tuple[Nodule, ...]:
    if not isinstance(items, list):
        raise ValueError(f"{where}.nodules: expected a list, got {type(items).__name__}")
    out: list[Nodule] = []
    probe = PhantomMap("", {}, origin, size, thick, ())
    for i, d in enumerate(items):
        w = f"{where}.nodules[{i}]"
        _object(w, d, ("x_mm", "y_mm", "depth_mm", "diameter_mm", "label"),
                ("x_mm", "y_mm", "depth_mm"))
        n = Nodule(_number(f"{w}.x_mm", d["x_mm"]), _number(f"{w}.y_mm", d["y_mm"]),
                   _number(f"{w}.depth_mm", d["depth_mm"], nonneg=True),
                   _number(f"{w}.diameter_mm", d.get("diameter_mm", 16.0), positive=True),
                   _label(f"{w}.label", d.get("label", "")))
        r = n.diameter_mm / 2
        if not probe.contains(n.x_mm, n.y_mm, r):
            raise ValueError(
                f"{w}: expected the whole nodule (centre ({n.x_mm}, {n.y_mm}) mm, radius "
                f"{r} mm) inside the phantom [{origin[0]}, {origin[0] + size[0]}] x "
                f"[{origin[1]}, {origin[1] + size[1]}] mm")
        if n.depth_mm + n.diameter_mm > thick:
            raise ValueError(f"{w}.depth_mm: expected depth + diameter <= thickness_mm = "
                             f"{thick} mm, got {n.depth_mm} + {n.diameter_mm}")
        for j, o in enumerate(out):
            dist = math.hypot(n.x_mm - o.x_mm, n.y_mm - o.y_mm)
            if dist < r + o.diameter_mm / 2:
                raise ValueError(f"{w}: overlaps nodules[{j}] (centres {dist:.1f} mm apart, "
                                 f"expected >= {r + o.diameter_mm / 2} mm)")
        out.append(n)
    return tuple(out)


def _empty_sites(where, items, nodules, origin, size) -> tuple[EmptySite, ...]:
    if not isinstance(items, list):
        raise ValueError(f"{where}.empty_sites: expected a list, got {type(items).__name__}")
    out = []
    probe = PhantomMap("", {}, origin, size, 1.0, ())
    for i, d in enumerate(items):
        w = f"{where}.empty_sites[{i}]"
        _object(w, d, ("x_mm", "y_mm", "label"), ("x_mm", "y_mm"))
        s = EmptySite(_number(f"{w}.x_mm", d["x_mm"]), _number(f"{w}.y_mm", d["y_mm"]),
                      _label(f"{w}.label", d.get("label", "none")))
        if not s.label:
            raise ValueError(f"{w}.label: expected a non-empty label")
        if not probe.contains(s.x_mm, s.y_mm):
            raise ValueError(f"{w}: expected ({s.x_mm}, {s.y_mm}) mm inside the phantom")
        for j, n in enumerate(nodules):
            dist = math.hypot(s.x_mm - n.x_mm, s.y_mm - n.y_mm)
            if dist < n.diameter_mm / 2 + EMPTY_CLEARANCE_MM:
                raise ValueError(f"{w}: lies {dist:.1f} mm from nodules[{j}]; expected >= "
                                 f"{n.diameter_mm / 2 + EMPTY_CLEARANCE_MM} mm (no nodule)")
        out.append(s)
    return tuple(out)


def _sweep_lines(where, items, m: PhantomMap) -> tuple[SweepLine, ...]:
    if not isinstance(items, list):
        raise ValueError(f"{where}.sweep_lines: expected a list, got {type(items).__name__}")
    targets = m.targets()
    out = []
    for i, d in enumerate(items):
        w = f"{where}.sweep_lines[{i}]"
        _object(w, d, ("target", "direction", "through_mm"),
                ("target", "direction", "through_mm"))
        if d["target"] not in targets:
            raise ValueError(f"{w}.target: expected a label of the map's nodules or empty "
                             f"sites {sorted(targets)}, got {d['target']!r}")
        if d["direction"] not in DIRECTIONS:
            raise ValueError(f"{w}.direction: expected one of {DIRECTIONS}, got "
                             f"{d['direction']!r}")
        x, y = _pair(f"{w}.through_mm", d["through_mm"])
        if not m.contains(x, y):
            raise ValueError(f"{w}.through_mm: expected ({x}, {y}) mm inside the phantom")
        out.append(SweepLine(d["target"], d["direction"], (x, y)))
    return tuple(out)


def _simulation(where, sim) -> dict:
    if not isinstance(sim, dict):
        raise ValueError(f"{where}.simulation: expected a JSON object, got {sim!r}")
    for k, v in sim.items():
        if k not in SIM_KEYS:
            raise ValueError(f"{where}.simulation.{k}: unknown key; expected keys from "
                             f"{list(SIM_KEYS)}")
        if k == "surface_seed":
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{where}.simulation.surface_seed: expected an int, got {v!r}")
        else:
            _number(f"{where}.simulation.{k}", v)
    return dict(sim)


def load_map(path: str | os.PathLike) -> PhantomMap:
    """Read and validate a phantom map JSON file.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not JSON, or any refusal of :func:`from_dict` (naming the field).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such phantom map")
    return from_dict(read_json(p, p.name), p.name)


def save_map(m: PhantomMap, path: str | os.PathLike) -> None:
    """Write a phantom map as JSON (validated by reading it back first)."""
    doc = m.to_dict()
    from_dict(doc)
    Path(path).write_text(json.dumps(doc, indent=1) + "\n")


def default_map() -> PhantomMap:
    """The shipped example map (``jaxpalp/data/phantom_map_v1.json``): the simulator's
    calibration phantom, Ecoflex 00-10, 25 mm thick, the paper's 16 mm nodules 2, 4, 6 and
    8 mm deep and one no-nodule site, spaced so that no sweep over one reaches another and
    every sweep of the paper's protocol stays inside the default safety workspace."""
    doc = json.loads(resources.files("jaxpalp.data").joinpath(DEFAULT_MAP).read_text())
    return from_dict(doc, DEFAULT_MAP)


# ---------------------------------------------------------------------------------------
# The simulator's phantom
# ---------------------------------------------------------------------------------------


def to_sim_phantom(m: PhantomMap, surface=None):
    """The simulator's :class:`jaxpalp.sim.Phantom` of a map: its nodules (all present)
    and thickness, the ``simulation`` parameters, and a random surface from
    ``simulation.surface_seed`` (``jaxpalp.sim.random_surface``, covering the phantom)
    unless ``surface`` is given.

    Raises:
        ValueError: nodules of different diameters (the simulator holds one radius per
            nodule but ``ecoflex_phantom`` takes one diameter), or a bad parameter.
    """
    import jax

    from ..sim.phantom import ecoflex_phantom, random_surface

    sim = dict(m.simulation)
    if surface is None:
        kw = {"rms_mm": sim["surface_rms_mm"]} if "surface_rms_mm" in sim else {}
        if "surface_correlation_mm" in sim:
            kw["correlation_mm"] = sim["surface_correlation_mm"]
        (x0, y0), (sx, sy) = m.origin_mm, m.size_mm
        surface = random_surface(jax.random.key(int(sim.get("surface_seed", 0))),
                                 size_mm=(sx, sy), origin_mm=(x0, y0), **kw)
    for k in ("surface_seed", "surface_rms_mm", "surface_correlation_mm"):
        sim.pop(k, None)
    diam = {n.diameter_mm for n in m.nodules}
    if len(diam) > 1:
        raise ValueError(f"phantom.nodules: the simulator takes one diameter for every "
                         f"nodule, got {sorted(diam)} mm")
    extra = {"nodule_diameter_mm": diam.pop()} if diam else {}
    return ecoflex_phantom(
        surface=surface, thickness_mm=m.thickness_mm,
        nodule_depth_mm=[n.depth_mm for n in m.nodules],
        nodule_x_mm=[n.x_mm for n in m.nodules], nodule_y_mm=[n.y_mm for n in m.nodules],
        **extra, **sim)


def from_sim_phantom(phantom, *, name: str = "", tissue: dict | None = None,
                     origin_mm=None, size_mm=None, labels=None, empty_sites=(),
                     simulation: dict | None = None) -> PhantomMap:
    """Write a simulator :class:`jaxpalp.sim.Phantom` as a map (present nodules only).

    Args:
        phantom: the simulator's phantom.
        name, tissue: the map's name and tissue description.
        origin_mm, size_mm: the phantom's extent (default: its surface's grid).
        labels: one label per present nodule (default: ``d{depth:g}``).
        empty_sites: :class:`EmptySite` s.
        simulation: the ``simulation`` parameters to record (default: the phantom's
            material parameters; the surface is not stored, only its seed if given here).
    """
    import numpy as np

    present = np.asarray(phantom.nodule_present) > 0.5
    d = np.asarray(phantom.nodule_depth_mm, float)[present]
    x = np.asarray(phantom.nodule_x_mm, float)[present]
    y = np.asarray(phantom.nodule_y_mm, float)[present]
    r = np.asarray(phantom.nodule_radius_mm, float)[present]
    h = np.asarray(phantom.surface.height_mm)
    o = np.asarray(phantom.surface.origin_mm, float)
    s = float(phantom.surface.spacing_mm)
    origin = tuple(float(v) for v in (o if origin_mm is None else origin_mm))
    size = ((s * (h.shape[1] - 1), s * (h.shape[0] - 1)) if size_mm is None
            else tuple(float(v) for v in size_mm))
    labels = [f"d{v:g}" for v in d] if labels is None else list(labels)
    if simulation is None:
        simulation = {k: float(np.format_float_positional(np.float32(getattr(phantom, k))))
                      for k in SIM_KEYS if k in phantom._fields}
    doc = PhantomMap(
        name, dict(tissue or {}), origin, size, float(phantom.thickness_mm),
        tuple(Nodule(float(a), float(b), float(c), float(2 * e), str(lb))
              for a, b, c, e, lb in zip(x, y, d, r, labels, strict=True)),
        tuple(empty_sites), (), dict(simulation)).to_dict()
    return from_dict(doc)
