"""A differentiable reduced-order simulator of the VLM probe sweeping a silicone phantom.

``Phantom`` / ``Probe`` are PyTrees (traceable: grad w.r.t. nodule depth, tissue modulus,
joint stiffness), ``Protocol`` is static. ``simulate_raw`` is the jit / vmap / grad-able
array core, ``simulate_sweep`` returns a ``jaxpalp.recording.SweepRecording``, and
``campaign`` runs the paper's calibration protocol (15 stiffnesses x 5 conditions x 25
trials x 2 directions) into an xarray Dataset.

Modules: ``phantom`` and ``probe`` (the PyTrees), ``protocol`` (the static sweep
protocol, the z actuator, the robot's path), ``contact`` (Winkler / Ogden contact in
closed form), ``dynamics`` (quasi-static Newton for P1, P2, P4; the dynamic scan for P3),
``sensors`` (F/T force, positions, taxels), ``sweep`` (``simulate_raw`` composing them,
``simulate_sweep``, ``to_recording``), ``campaign`` (the calibration campaign) and
``campaign_io`` (its Dataset schema and netCDF file).
"""

from .campaign import CampaignResult, campaign
from .campaign_io import CONDITIONS, check_campaign, load_campaign, save_campaign
from .phantom import Phantom, Surface, ecoflex_phantom, flat_surface, random_surface
from .probe import PRESETS, Probe, vlm_probe
from .protocol import Protocol, default_protocol, lateral_protocol, longitudinal_protocol
from .sweep import RawSweep, simulate_raw, simulate_sweep, to_recording

__all__ = [
    "CONDITIONS",
    "CampaignResult",
    "campaign",
    "check_campaign",
    "load_campaign",
    "save_campaign",
    "PRESETS",
    "Phantom",
    "Probe",
    "Protocol",
    "RawSweep",
    "Surface",
    "default_protocol",
    "ecoflex_phantom",
    "flat_surface",
    "lateral_protocol",
    "longitudinal_protocol",
    "random_surface",
    "simulate_raw",
    "simulate_sweep",
    "to_recording",
    "vlm_probe",
]
