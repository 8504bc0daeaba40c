"""The soft-tissue phantom: a silicone layer on a rigid table, an uneven surface, a
plastic film and rigid spherical nodules.

The defaults are the paper's Ecoflex 00-10 phantom (Table 1 and "Soft tissue phantom
with nodules"): Ogden shear modulus 12.6 kPa, strain-hardening exponent 4.32, standard
linear solid (SLS) relaxation time 2.3 s and energy factor 0.6, static friction 0.1 with
the film, 25 mm thick, 16 mm acrylic nodules (E 3.2 GPa: rigid next to the silicone).

Everything is a PyTree of arrays so that a ``Phantom`` can be traced: ``jax.grad`` with
respect to the shear modulus or a nodule depth goes straight through the simulator.
Nodules live in fixed-size arrays with a ``present`` mask, so phantoms "with" and
"without" a nodule share one shape and one compiled simulator (vmap over conditions).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

#: Ecoflex 00-10, paper Table 1.
ECOFLEX_SHEAR_MODULUS_KPA = 12.605
ECOFLEX_OGDEN_ALPHA = 4.32
ECOFLEX_RELAXATION_TIME_S = 2.30
ECOFLEX_ENERGY_FACTOR = 0.6
FILM_FRICTION = 0.1
PHANTOM_THICKNESS_MM = 25.0
NODULE_DIAMETER_MM = 16.0
#: Load-spreading factor of the effective layer thickness over a nodule.
SPREADING_FACTOR = 3.0


class Surface(NamedTuple):
    """A smooth random height field of the phantom's top surface, on a regular grid.

    Attributes:
        height_mm: (ny, nx) surface height (mm) above the nominal plane z = 0.
        origin_mm: (2,) world (x, y) of ``height_mm[0, 0]`` (mm).
        spacing_mm: scalar grid spacing (mm).
    """

    height_mm: Float[Array, "ny nx"]
    origin_mm: Float[Array, "2"]
    spacing_mm: Float[Array, ""]


class Phantom(NamedTuple):
    """A silicone layer with rigid spherical nodules (a PyTree; every leaf may be traced).

    Attributes:
        thickness_mm: layer thickness H (mm), 25 in the paper.
        shear_modulus_kpa: Ogden initial shear modulus mu (kPa); Young's modulus 3 mu.
        ogden_alpha: Ogden strain-hardening exponent (4.32 for Ecoflex 00-10).
        relaxation_time_s: SLS relaxation time tau (s).
        energy_factor: SLS energy factor beta: the fraction of the instantaneous
            stiffness that relaxes away (long-term stiffness (1 - beta) x instantaneous).
        friction: static Coulomb friction with the film (0.1).
        friction_kinetic_ratio: kinetic / static friction (< 1 gives the velocity
            weakening behind stick-slip).
        friction_texture: relative spatial sd of the film friction (wrinkles).
        stribeck_velocity_mm_s: Stribeck velocity of the film friction (mm/s).
        presliding_mm: pre-sliding (stick) displacement of the soft contact (mm); the
            LuGre bristle stiffness is friction / presliding.
        surface: the uneven top surface.
        nodule_depth_mm: (n,) depth of each nodule: surface to the nodule's top (mm).
        nodule_x_mm, nodule_y_mm: (n,) world position of each nodule centre (mm).
        nodule_radius_mm: (n,) radius (mm), 8 for the paper's 16 mm spheres.
        nodule_present: (n,) 1.0 where the nodule exists, 0.0 for an empty slot.
    """

    thickness_mm: Float[Array, ""]
    shear_modulus_kpa: Float[Array, ""]
    ogden_alpha: Float[Array, ""]
    relaxation_time_s: Float[Array, ""]
    energy_factor: Float[Array, ""]
    friction: Float[Array, ""]
    friction_kinetic_ratio: Float[Array, ""]
    friction_texture: Float[Array, ""]
    stribeck_velocity_mm_s: Float[Array, ""]
    presliding_mm: Float[Array, ""]
    surface: Surface
    nodule_depth_mm: Float[Array, " n"]
    nodule_x_mm: Float[Array, " n"]
    nodule_y_mm: Float[Array, " n"]
    nodule_radius_mm: Float[Array, " n"]
    nodule_present: Float[Array, " n"]

    @property
    def youngs_modulus_kpa(self):
        """Small-strain Young's modulus 3 mu (kPa) of the incompressible silicone."""
        return 3.0 * self.shear_modulus_kpa


def random_surface(
    key: PRNGKeyArray,
    *,
    size_mm: tuple[float, float] = (400.0, 400.0),
    origin_mm: tuple[float, float] = (-200.0, -200.0),
    spacing_mm: float = 2.0,
    rms_mm: float = 0.12,
    correlation_mm: float = 15.0,
) -> Surface:
    """A smooth Gaussian random surface: white noise filtered by a Gaussian kernel (FFT).

    The paper attributes the spread of its experimental prominences, and the gap to its
    flat FE phantom, to a phantom that is not flat; this field is that unevenness.

    Args:
        key: PRNG key.
        size_mm: (x, y) extent of the field (mm); sweeps must stay inside it.
        origin_mm: world (x, y) of the first grid node (mm).
        spacing_mm: grid spacing (mm).
        rms_mm: root-mean-square height (mm).
        correlation_mm: correlation length of the Gaussian kernel (mm).

    Returns:
        A ``Surface`` with zero-mean heights of the requested RMS.
    """
    for name, v in (("spacing_mm", spacing_mm), ("correlation_mm", correlation_mm)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"random_surface.{name}: expected a finite value > 0, got {v}")
    if not (np.isfinite(rms_mm) and rms_mm >= 0):
        raise ValueError(f"random_surface.rms_mm: expected a finite value >= 0, got {rms_mm}")
    nx = int(round(size_mm[0] / spacing_mm)) + 1
    ny = int(round(size_mm[1] / spacing_mm)) + 1
    noise = jax.random.normal(key, (ny, nx))
    fx = jnp.fft.fftfreq(nx, d=spacing_mm)
    fy = jnp.fft.fftfreq(ny, d=spacing_mm)
    f2 = fy[:, None] ** 2 + fx[None, :] ** 2
    # Fourier transform of a Gaussian kernel exp(-r^2 / (2 l^2)).
    gain = jnp.exp(-2.0 * (jnp.pi * correlation_mm) ** 2 * f2)
    field = jnp.real(jnp.fft.ifft2(jnp.fft.fft2(noise) * gain))
    field = field - field.mean()
    field = field * (rms_mm / jnp.maximum(jnp.sqrt(jnp.mean(field**2)), 1e-12))
    return Surface(
        height_mm=field.astype(jnp.float32),
        origin_mm=jnp.asarray(origin_mm, jnp.float32),
        spacing_mm=jnp.asarray(spacing_mm, jnp.float32),
    )


def flat_surface() -> Surface:
    """A perfectly flat surface (the paper's FE phantom)."""
    return Surface(
        height_mm=jnp.zeros((2, 2), jnp.float32),
        origin_mm=jnp.asarray([-1e4, -1e4], jnp.float32),
        spacing_mm=jnp.asarray(2e4, jnp.float32),
    )


def ecoflex_phantom(
    *,
    surface: Surface | None = None,
    nodule_depth_mm=(),
    nodule_x_mm=(),
    nodule_y_mm=(),
    nodule_diameter_mm: float = NODULE_DIAMETER_MM,
    nodule_present=None,
    thickness_mm: float = PHANTOM_THICKNESS_MM,
    shear_modulus_kpa: float = ECOFLEX_SHEAR_MODULUS_KPA,
    ogden_alpha: float = ECOFLEX_OGDEN_ALPHA,
    relaxation_time_s: float = ECOFLEX_RELAXATION_TIME_S,
    energy_factor: float = ECOFLEX_ENERGY_FACTOR,
    friction: float = FILM_FRICTION,
    friction_kinetic_ratio: float = 0.6,
    friction_texture: float = 0.15,
    stribeck_velocity_mm_s: float = 30.0,
    presliding_mm: float = 0.5,
) -> Phantom:
    """The paper's Ecoflex 00-10 phantom with zero or more nodules (validated).

    The arguments from ``thickness_mm`` on are the fields of ``Phantom`` of those names.

    Args:
        surface: top surface; a flat one if None.
        nodule_depth_mm, nodule_x_mm, nodule_y_mm: per-nodule depth (surface to top of
            the sphere) and world centre (mm); equal lengths, possibly empty.
        nodule_diameter_mm: sphere diameter (mm), 16 in the paper.
        nodule_present: optional (n,) 0/1 mask; all ones by default.

    Raises:
        ValueError: naming the field, for non-finite or out-of-range values, or a
            nodule that does not fit inside the layer.
    """
    scalars = {
        "thickness_mm": thickness_mm,
        "shear_modulus_kpa": shear_modulus_kpa,
        "ogden_alpha": ogden_alpha,
        "relaxation_time_s": relaxation_time_s,
        "friction": friction,
        "nodule_diameter_mm": nodule_diameter_mm,
        "stribeck_velocity_mm_s": stribeck_velocity_mm_s,
        "presliding_mm": presliding_mm,
    }
    for name, v in scalars.items():
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"Phantom.{name}: expected a finite value > 0, got {v}")
    if not (0.0 <= energy_factor < 1.0):
        raise ValueError(f"Phantom.energy_factor: expected a value in [0, 1), got {energy_factor}")
    if not (0.0 < friction_kinetic_ratio <= 1.0):
        raise ValueError(
            "Phantom.friction_kinetic_ratio: expected a value in (0, 1], "
            f"got {friction_kinetic_ratio}"
        )
    if not (0.0 <= friction_texture < 1.0):
        raise ValueError(
            f"Phantom.friction_texture: expected a value in [0, 1), got {friction_texture}"
        )
    d = np.atleast_1d(np.asarray(nodule_depth_mm, np.float64))
    x = np.atleast_1d(np.asarray(nodule_x_mm, np.float64))
    y = np.atleast_1d(np.asarray(nodule_y_mm, np.float64))
    if not (d.shape == x.shape == y.shape) or d.ndim != 1:
        raise ValueError(
            "Phantom.nodule_depth_mm/nodule_x_mm/nodule_y_mm: expected 1-D sequences of "
            f"equal length, got shapes {d.shape}, {x.shape}, {y.shape}"
        )
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("Phantom.nodule_*: expected finite nodule depths and positions")
    if np.any(d < 0) or np.any(d + nodule_diameter_mm > thickness_mm):
        raise ValueError(
            f"Phantom.nodule_depth_mm: expected 0 <= depth <= thickness - diameter "
            f"= {thickness_mm - nodule_diameter_mm} mm, got {d.tolist()}"
        )
    present = np.ones_like(d) if nodule_present is None else np.asarray(nodule_present, float)
    if present.shape != d.shape:
        raise ValueError(
            f"Phantom.nodule_present: expected shape {d.shape}, got {present.shape}"
        )
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return Phantom(
        thickness_mm=f32(thickness_mm),
        shear_modulus_kpa=f32(shear_modulus_kpa),
        ogden_alpha=f32(ogden_alpha),
        relaxation_time_s=f32(relaxation_time_s),
        energy_factor=f32(energy_factor),
        friction=f32(friction),
        friction_kinetic_ratio=f32(friction_kinetic_ratio),
        friction_texture=f32(friction_texture),
        stribeck_velocity_mm_s=f32(stribeck_velocity_mm_s),
        presliding_mm=f32(presliding_mm),
        surface=flat_surface() if surface is None else surface,
        nodule_depth_mm=f32(d),
        nodule_x_mm=f32(x),
        nodule_y_mm=f32(y),
        nodule_radius_mm=f32(np.full_like(d, nodule_diameter_mm / 2.0)),
        nodule_present=f32(present),
    )


def surface_height_mm(surface: Surface, x_mm, y_mm):
    """Bilinear interpolation of the surface height (mm) at world (x, y) (mm), any shape.

    Hand-written (not ``jax.scipy.ndimage.map_coordinates``) because it runs inside the
    simulator's scan with clamped edges and must stay cheap and differentiable in x, y.
    """
    h = surface.height_mm
    ny, nx = h.shape
    u = (x_mm - surface.origin_mm[0]) / surface.spacing_mm
    v = (y_mm - surface.origin_mm[1]) / surface.spacing_mm
    u = jnp.clip(u, 0.0, nx - 1.001)
    v = jnp.clip(v, 0.0, ny - 1.001)
    i = jnp.floor(u).astype(jnp.int32)
    j = jnp.floor(v).astype(jnp.int32)
    fu = u - i
    fv = v - j
    h00 = h[j, i]
    h01 = h[j, i + 1]
    h10 = h[j + 1, i]
    h11 = h[j + 1, i + 1]
    return (h00 * (1 - fu) + h01 * fu) * (1 - fv) + (h10 * (1 - fu) + h11 * fu) * fv


def layer_thickness_mm(phantom: Phantom, x_mm, y_mm, softness_mm: float = 0.5):
    """Effective silicone thickness (mm) between the surface point (x, y) and rigid matter.

    A column of a Winkler foundation over the table is H thick. Over a rigid sphere of
    radius R whose top is d deep (centre at depth c = d + R), the column above the sphere
    is d + R - sqrt(R^2 - rho^2) thick at horizontal distance rho; it jumps to H at the
    sphere's rim, which a point-sampled foundation would turn into force spikes. The model
    uses the smooth load-spreading form d + k_s (sqrt(rho^2 + c^2) - c), which equals d
    over the top and, with the spreading factor k_s = 3, follows the column closely to the
    rim (d + R at rho = R) and reaches H within about 2 R. The minimum with H is smooth
    (H - softplus(H - h)) so gradients exist everywhere, including w.r.t. d.

    Args:
        phantom: the phantom.
        x_mm, y_mm: world coordinates (mm), broadcastable.
        softness_mm: the smoothing length of the min (mm).

    Returns:
        Local thickness (mm), the broadcast shape of ``x_mm`` and ``y_mm``.
    """
    x = jnp.asarray(x_mm)[..., None]
    y = jnp.asarray(y_mm)[..., None]
    c = phantom.nodule_depth_mm + phantom.nodule_radius_mm
    rho2 = (x - phantom.nodule_x_mm) ** 2 + (y - phantom.nodule_y_mm) ** 2
    h_nod = phantom.nodule_depth_mm + SPREADING_FACTOR * (jnp.sqrt(rho2 + c * c) - c)
    h = phantom.thickness_mm
    # Shielding by each present nodule; absent slots shield nothing.
    shield = jax.nn.softplus((h - h_nod) / softness_mm) * softness_mm * phantom.nodule_present
    return h - jnp.max(shield, axis=-1, initial=0.0)
