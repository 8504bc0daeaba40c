"""SimRig: the simulator as a rig, with a phantom that hides one nodule (or none).

Two sensing models, one rig:

* ``model="physics"``: every sweep runs :func:`jaxpalp.sim.simulate_sweep` (the
  reduced-order probe-phantom simulator: Winkler contact, SLS relaxation, LuGre
  stick-slip through the VLM joint) on an Ecoflex 00-10 phantom with the hidden nodule.
  Its prominences follow the simulator, so pair it with sensor tables fitted on the
  simulator (``models.default_tables``). Each direction's protocol is compiled once per
  process (tens of seconds on a small CPU), then a sweep takes tens of milliseconds.
* ``model="table"``: the prominence is drawn from the sensor table the controller uses
  (:meth:`jaxpalp.MixtureTable.sample` at the commanded stiffness and the hidden nodule's
  depth cell; the "no nodule" cell when the nodule is out of the probe's reach), and a
  recording is rendered around it (:mod:`hw.sim_render`): the paper's timeline
  (approach, indentation, sweep, hold), a relaxing contact force, a peak of that
  prominence where the probe passes the nodule, sensor noise and quantisation, and a
  tactile bump under the taxels near it.
  No compilation: the fast mode of tests and the notebook's reduced mode. The default
  is "physics".

Coordinates are the stage's (mm). The nodule's reported position is its centre; the
rendered (table) recordings place the force peak where the probe's reported point passes
the nodule's y (lateral) or x (longitudinal), as the paper reads y_n and x_n off the
probe position at the force peak.

The rig enforces the force limit itself: a sweep whose force exceeds
``safety.max_force_n`` is cut at that sample, the probe retracted, the rig left in state
"aborted", and :class:`hw.safety.SafetyAbort` raised with the partial recording.
"""

from __future__ import annotations

import math
import threading
import time

import jax
import numpy as np

from jaxpalp.grid import DIRECTIONS, Grid
from jaxpalp.recording import SweepRecording
from jaxpalp.sensor import MixtureTable

from .errors import RigError
from .rig import RigStatus, SweepCommand
from .safety import (
    DEFAULT_SAFETY,
    SafetyAbort,
    SafetyLimits,
    force_exceedance,
    force_limit_detail,
    in_stiffness_range,
    stiffness_range_text,
)
from .sim_render import render_recording

SIM_MODELS = ("physics", "table")
#: The default hidden nodule position (mm): the demo's.
DEFAULT_NODULE_XY_MM = (20.0, 60.0)
#: Nodule radius (mm) of the paper's 16 mm acrylic spheres.
NODULE_RADIUS_MM = 8.0

#: Palm footprint behind the tip edge (mm along -x), ~40 mm palm at 32 degrees, and
#: half its width (mm): a nodule farther than its radius from the footprint is out of
#: reach of a sweep.
_PALM_X_MM = 34.0
_PALM_HALF_WIDTH_MM = 10.0


class SimRig:
    """The simulated rig (implements :class:`hw.rig.Rig`).

    Args:
        depth_mm: depth of the hidden nodule (surface to its top, mm), or None for no
            nodule. The "table" model needs a depth within the grid's range.
        nodule_xy_mm: (x, y) of the nodule's centre (mm).
        seed: seed of the phantom's surface and of every sweep's noise (a sweep's random
            stream depends only on the seed and the command's ``sequence``, so a resumed
            session sees the sweeps an uninterrupted one would).
        model: "physics" or "table" (see the module docstring).
        grid, tables: the grid and the {"lateral", "longitudinal"} sensor tables the
            "table" model samples from (default: the shipped synthetic tables).
        safety: limits the rig enforces itself (the force limit).
        surface_rms_mm: RMS height of the phantom's uneven surface ("physics"), mm;
            None: the simulator's default (``jaxpalp.sim.random_surface``), the surface
            the shipped model was fitted on.
        pace: wall-clock pacing: each sweep takes at least ``pace`` times its simulated
            duration (0: as fast as the computer allows; 1: real time).
        tissue_id: the recordings' tissue id.
        phantom: a :class:`jaxpalp.sim.Phantom` with any number of nodules (e.g.
            :func:`jaxpalp.lab.phantom_map.to_sim_phantom` of a phantom map) instead of the
            one hidden nodule (``depth_mm`` and ``nodule_xy_mm`` are then ignored); the
            "table" model samples the depth cell of the first nodule in reach.

    Raises:
        ValueError: naming the field, for a bad depth, position, model or table.
    """

    kind = "sim"

    def __init__(
        self,
        depth_mm: float | None = 4.0,
        nodule_xy_mm: tuple[float, float] = DEFAULT_NODULE_XY_MM,
        *,
        seed: int = 0,
        model: str = "physics",
        grid: Grid | None = None,
        tables: dict[str, MixtureTable] | None = None,
        safety: SafetyLimits = DEFAULT_SAFETY,
        surface_rms_mm: float | None = None,
        tissue_id: str = "sim-ecoflex-00-10",
        pace: float = 0.0,
        phantom=None,
    ):
        if model not in SIM_MODELS:
            raise ValueError(f"model: expected one of {SIM_MODELS}, got {model!r}")
        xy = np.asarray(nodule_xy_mm, np.float64).reshape(-1)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise ValueError(f"nodule_xy_mm: expected 2 finite numbers (mm), got {nodule_xy_mm!r}")
        if depth_mm is not None and not (math.isfinite(float(depth_mm)) and depth_mm > 0):
            raise ValueError(f"depth_mm: expected a finite depth > 0 mm or None, got {depth_mm!r}")
        if not isinstance(safety, SafetyLimits):
            raise ValueError(f"safety: expected a SafetyLimits, got {type(safety).__name__}")
        self.depth_mm = None if depth_mm is None else float(depth_mm)
        self.nodule_xy_mm = (float(xy[0]), float(xy[1]))
        self.seed = int(seed)
        self.model = model
        self.safety = safety
        self.tissue_id = tissue_id
        self.surface_rms_mm = None if surface_rms_mm is None else float(surface_rms_mm)
        if not (math.isfinite(float(pace)) and pace >= 0):
            raise ValueError(f"pace: expected a finite factor >= 0, got {pace!r}")
        self.pace = float(pace)
        self._key = jax.random.key(self.seed)
        self._stiffness = float("nan")
        self._position = (float("nan"), float("nan"))
        self._zero = float("nan")
        self._zero_xy: tuple[float, float] | None = None
        self._sweeps = 0
        self._state = "idle"
        self._last_abort: str | None = None
        self._stopping = threading.Event()
        self._given = phantom
        if phantom is not None:
            self.depth_mm = None
        if model == "table":
            self._build_table(grid, tables)
        else:
            self._build_physics()

    # -- configuration -------------------------------------------------------------------

    def _build_table(self, grid: Grid | None, tables: dict[str, MixtureTable] | None) -> None:
        """The "table" model: the tables to sample and the hidden nodule's depth cell."""
        if tables is None or grid is None:
            from jaxpalp.io import load_synthetic_tables

            g, t, _ = load_synthetic_tables()
            grid = g if grid is None else grid
            tables = t if tables is None else tables
        for d in DIRECTIONS:
            if d not in tables or not isinstance(tables[d], MixtureTable):
                raise ValueError(f"tables[{d!r}]: expected a jaxpalp.MixtureTable")
        self.grid, self.tables = grid, tables
        if self._given is not None:
            self._map_nodules = self._phantom_cells(grid)
            return
        if self.depth_mm is None:
            self._cell = grid.n_depth
            return
        lo, hi = float(grid.depths[0]), float(grid.depths[-1])
        if not lo - 1e-9 <= self.depth_mm <= hi + 1e-9:
            raise ValueError(f"depth_mm: expected a depth in the grid's [{lo}, {hi}] "
                             f"mm for the 'table' model, got {self.depth_mm}")
        self._cell = grid.depth_index(self.depth_mm)

    def _build_physics(self) -> None:
        from jaxpalp.sim import ecoflex_phantom, random_surface, vlm_probe

        if self._given is not None:
            self._phantom, self._probe = self._given, vlm_probe()
            return
        rms = {} if self.surface_rms_mm is None else {"rms_mm": self.surface_rms_mm}
        surface = random_surface(jax.random.fold_in(self._key, 2**20), **rms)
        if self.depth_mm is None:
            self._phantom = ecoflex_phantom(surface=surface)
        else:
            self._phantom = ecoflex_phantom(surface=surface, nodule_depth_mm=(self.depth_mm,),
                                            nodule_x_mm=(self.nodule_xy_mm[0],),
                                            nodule_y_mm=(self.nodule_xy_mm[1],))
        self._probe = vlm_probe()

    def describe(self) -> dict:
        nodule = None if self.depth_mm is None else {
            "depth_mm": self.depth_mm, "x_mm": self.nodule_xy_mm[0],
            "y_mm": self.nodule_xy_mm[1]}
        return {"kind": self.kind, "model": self.model, "seed": self.seed, "nodule": nodule,
                "tissue_id": self.tissue_id, "pace": self.pace,
                **({} if self._given is None else {"phantom": self._phantom_nodules()}),
                "safety": self.safety.to_dict()}

    # -- the Rig protocol ----------------------------------------------------------------

    def status(self) -> RigStatus:
        return RigStatus(self._state, self._state not in ("fault", "closed"), self._stiffness,
                         self._position, self._zero, self._sweeps, self._last_abort)

    def _check_open(self) -> None:
        if self._state == "closed":
            raise RigError("rig: closed")

    def find_zero(self, x_mm: float, y_mm: float) -> float:
        """Height (mm) of the surface at (x, y): where the undeflected tip first touches."""
        self._check_open()
        if self.model == "physics":
            from jaxpalp.sim.phantom import surface_height_mm

            z = float(surface_height_mm(self._phantom.surface, float(x_mm), float(y_mm)))
        else:
            z = 0.0
        self._zero = z
        self._position = self._zero_xy = (float(x_mm), float(y_mm))
        return z

    def set_stiffness(self, stiffness_nm_per_rad: float) -> float:
        self._check_open()
        if not in_stiffness_range(stiffness_nm_per_rad, self.safety):
            raise ValueError(f"{stiffness_range_text(self.safety)}, got "
                             f"{stiffness_nm_per_rad!r}")
        self._stiffness = float(stiffness_nm_per_rad)
        return self._stiffness

    def sweep(self, command: SweepCommand) -> SweepRecording:
        self._check_sweepable(command)
        self._stopping.clear()
        self._state = "sweeping"
        t_start = time.monotonic()
        key = jax.random.fold_in(self._key, command.sequence)
        rec = self._physics(key, command) if self.model == "physics" else self._table(key, command)
        self._sweeps += 1
        if self.pace > 0:
            span = float(rec.force_time[-1] - rec.force_time[0])
            self._stopping.wait(max(0.0, self.pace * span - (time.monotonic() - t_start)))
        if self._stopping.is_set():
            self._abort_stopped(command, rec, t_start)
        self._abort_over_force_limit(command, rec)
        self._state, self._position = "idle", command.end_mm
        return rec

    def _check_sweepable(self, command: SweepCommand) -> None:
        """Refuse a sweep on a closed rig, of another type, or at another stiffness."""
        self._check_open()
        if not isinstance(command, SweepCommand):
            raise ValueError(f"command: expected a SweepCommand, got {type(command).__name__}")
        if not math.isfinite(self._stiffness):
            raise ValueError("stiffness: expected set_stiffness before the first sweep")
        if abs(command.stiffness_nm_per_rad - self._stiffness) > 1e-9:
            raise ValueError(f"command.stiffness_nm_per_rad: expected the stiffness set, "
                             f"{self._stiffness}, got {command.stiffness_nm_per_rad}")

    def _abort_over_force_limit(self, command: SweepCommand, rec: SweepRecording) -> None:
        """The rig's own force limit: cut the recording, retract, raise SafetyAbort."""
        i = force_exceedance(rec, self.safety)
        if i is None:
            return
        self._state, self._last_abort = "aborted", "force_limit"
        self._position = command.start_mm
        raise SafetyAbort(
            "force_limit",
            f"{force_limit_detail(rec, self.safety, i)} "
            f"(sweep {command.sequence} aborted, probe retracted)",
            _truncate(rec, float(rec.force_time[i])),
        )

    def stop(self) -> None:
        """Abort the running sweep (it raises SafetyAbort "stop") and retract; between
        sweeps, retract only. Safe to call from another thread."""
        self._stopping.set()

    def _abort_stopped(self, command: SweepCommand, rec: SweepRecording, t_start: float):
        """A stopped sweep: the recording up to the stop (in simulated time), retracted."""
        elapsed = (time.monotonic() - t_start) / self.pace if self.pace > 0 else 0.0
        self._state, self._last_abort = "aborted", "stop"
        self._position = command.start_mm
        raise SafetyAbort("stop", f"sweep {command.sequence} stopped on request after "
                                  f"{elapsed:.2f} s, probe retracted",
                          _truncate(rec, float(rec.force_time[0]) + elapsed))

    def close(self) -> None:
        self._state = "closed"

    # -- sensing models ------------------------------------------------------------------

    def _protocol(self, command: SweepCommand):
        from jaxpalp.sim import default_protocol

        return default_protocol(command.direction, indentation_mm=command.indentation_mm,
                                length_mm=command.length_mm,
                                speed_mm_s=command.speed_mm_per_s,
                                zero_along_mm=self._zero_along(command))

    def _zero_along(self, command: SweepCommand) -> float:
        """How far along ``command``'s line (mm) the last ``find_zero`` was: the simulated
        sweep's zero indentation is found there (0: at its start, or off the line)."""
        zx, zy = self._zero_xy or command.start_mm
        (x0, y0), (x1, y1) = command.start_mm, command.end_mm
        ux, uy = (x1 - x0) / command.length_mm, (y1 - y0) / command.length_mm
        along = (zx - x0) * ux + (zy - y0) * uy
        across = abs((zx - x0) * uy - (zy - y0) * ux)
        if across > 1.0 or not 0.0 <= along <= command.length_mm:
            return 0.0
        return float(along)

    def _physics(self, key, command: SweepCommand) -> SweepRecording:
        from jaxpalp.sim import simulate_sweep

        probe = self._probe.with_stiffness(command.stiffness_nm_per_rad)
        return simulate_sweep(key, self._phantom, probe, self._protocol(command),
                              command.start_mm, tissue_id=self.tissue_id, sim_model="physics",
                              sequence=command.sequence)

    def _phantom_nodules(self) -> list[dict]:
        """The given phantom's present nodules: depth, x, y (mm)."""
        p = self._given
        keep = np.asarray(p.nodule_present) > 0.5
        return [{"depth_mm": float(d), "x_mm": float(x), "y_mm": float(y)} for d, x, y in zip(
            np.asarray(p.nodule_depth_mm)[keep], np.asarray(p.nodule_x_mm)[keep],
            np.asarray(p.nodule_y_mm)[keep], strict=True)]

    def _phantom_cells(self, grid: Grid) -> list[tuple[int, tuple[float, float]]]:
        """The "table" model of a given phantom: (depth cell, (x, y)) of each nodule."""
        lo, hi = float(grid.depths[0]), float(grid.depths[-1])
        out = []
        for i, n in enumerate(self._phantom_nodules()):
            if not lo - 1e-9 <= n["depth_mm"] <= hi + 1e-9:
                raise ValueError(f"phantom.nodule_depth_mm[{i}]: expected a depth in the "
                                 f"grid's [{lo}, {hi}] mm for the 'table' model, got "
                                 f"{n['depth_mm']}")
            out.append((grid.depth_index(n["depth_mm"]), (n["x_mm"], n["y_mm"])))
        return out

    def _reached(self, command: SweepCommand):
        """(depth cell or None, (x, y)) of the first nodule under the probe's path during
        the sweep, or None."""
        if self._given is not None:
            nodules = (self._map_nodules if self.model == "table" else
                       [(None, (n["x_mm"], n["y_mm"])) for n in self._phantom_nodules()])
        elif self.depth_mm is None:
            return None
        else:
            nodules = [(getattr(self, "_cell", None), self.nodule_xy_mm)]
        x0, y0 = command.start_mm
        r = NODULE_RADIUS_MM
        for cell, (nx, ny) in nodules:
            if command.direction == "lateral":
                hit = (x0 - _PALM_X_MM - r <= nx <= x0 + r
                       and y0 - r <= ny <= y0 + command.length_mm + r)
            else:
                hit = (abs(ny - y0) <= _PALM_HALF_WIDTH_MM + r
                       and x0 - command.length_mm - r <= nx <= x0 + r)
            if hit:
                return cell, (nx, ny)
        return None

    def in_reach(self, command: SweepCommand) -> bool:
        """Whether a nodule lies under the probe's path during the sweep."""
        return self._reached(command) is not None

    def _table(self, key, command: SweepCommand) -> SweepRecording:
        """The "table" model: a prominence drawn from the table at the commanded stiffness
        and the nodule's depth cell (the "no nodule" cell out of reach), clipped at 0 N,
        rendered into a recording by :func:`hw.sim_render.render_recording`."""
        k_f, k_noise = jax.random.split(key)
        rng = np.random.default_rng(np.asarray(jax.random.key_data(k_noise)).astype(np.uint32))
        grid, table = self.grid, self.tables[command.direction]
        reach = self._reached(command)
        cell = reach[0] if reach else grid.n_depth
        k_index = grid.stiffness_index(command.stiffness_nm_per_rad)
        prominence = max(float(table.sample(k_f, k_index, cell)), 0.0)
        return render_recording(self._protocol(command), command, prominence,
                                reach[1] if reach else None, rng, self.tissue_id)


def _truncate(rec: SweepRecording, t_abort_s: float) -> SweepRecording | None:
    """The recording up to the abort instant (None if too short to be a valid recording)."""
    def cut(t):
        return None if t is None else int(np.searchsorted(np.asarray(t), t_abort_s, "right"))

    nf, npos, nt = cut(rec.force_time), cut(rec.position_time), cut(rec.tactile_time)
    try:
        return SweepRecording.from_arrays(
            direction=rec.direction, stiffness=float(rec.stiffness),
            force_time=rec.force_time[:nf], force=rec.force[:nf],
            indentation=None if rec.indentation is None else rec.indentation[:nf],
            position_time=rec.position_time[:npos], x=rec.x[:npos], y=rec.y[:npos],
            tactile_time=None if rec.tactile is None else rec.tactile_time[:nt],
            tactile=None if rec.tactile is None else rec.tactile[:nt],
            taxel_positions=rec.taxel_positions,
            commanded_start_mm=tuple(np.asarray(rec.commanded_start_mm, float)),
            commanded_length_mm=float(rec.commanded_length_mm),
            commanded_speed_mm_per_s=float(rec.commanded_speed_mm_per_s),
            commanded_indentation_mm=float(rec.commanded_indentation_mm),
            tissue_id=rec.tissue_id, tactile_full_scale=rec.tactile_full_scale,
            extra=dict(rec.extra, aborted=True),
        )
    except ValueError:
        return None

