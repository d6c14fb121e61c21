"""Physical (SI / field) units in and out of the scaled model.

Scaling (seed §2.4.3): lengths by ℓ1, the bit-to-first-stabilizer distance; forces by
F* = 3EI/ℓ1²; moments by M* = F*ℓ1. The scaled beam equation u'''' = 3q of the model
follows from EI·(ℓ1 ũ)'''' / ℓ1⁴ = w: ũ'''' = w ℓ1³/EI = 3 (w ℓ1/F*), so the scaled
distributed weight is w̃ = w ℓ1 / F* (a force per length times a length, over a force).

Bit/rock law (seed §2.4.2, 2.4.7–2.4.14): with axial penetration per revolution d1 [m]
and angular penetration φ [rad] per revolution, F_axial = H1 d1, lateral force
H2, H3 times the lateral penetration, moment H4, H5 times the angular penetration.
H1, H2, H3 are forces per length [N/m]; H4, H5 moments per radian [N·m]. The active
weight on bit is W = H1 d1 (total weight on bit minus the bluntness term G1). Then

    η = √(H2² + H3²)/H1          (dimensionless),
    χ = √(H4² + H5²)/(H1 ℓ1²)    (dimensionless: N·m / (N/m · m²)),
    ϖ = atan2(H3, H2),  ς = atan2(H5, H4),
    Π = W/F*,  ηΠ = η W/F*,  ε = χ/η = √(H4² + H5²)/(√(H2² + H3²) ℓ1²)

(ε is independent of W and of H1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._params import Params, _float, _values
from ._survey import COURSE_LENGTH, _angle_between, tangent_to_angles, well_path

if TYPE_CHECKING:  # annotations only (`bpm_jax._typing`)
    from ._trajectory import TrajectoryBase
    from ._typing import ArrayLike


__all__ = ["Scales", "ScaledSetup", "from_physical", "FieldTrajectory", "to_field"]

_DEG = 180.0 / math.pi


class Scales(NamedTuple):
    """The scales that map the model's variables to SI units (a pytree).

    - `length`: ℓ1 [m], bit to first stabilizer; ξ = L/ℓ1.
    - `force`: F* = 3EI/ℓ1² [N].

    The moment scale M* = F*ℓ1 [N·m] is `moment`. Methods convert scaled values
    to and from SI/field units (pure `jnp`, usable under `jit` and `grad`).
    """

    length: Any
    force: Any

    @classmethod
    def from_stiffness(cls, length, flexural_stiffness) -> Scales:
        """Scales of a BHA with ℓ1 = `length` [m] and EI = `flexural_stiffness` [N·m²]."""
        ell = _float(length)
        return cls(ell, 3.0 * _float(flexural_stiffness) / (ell * ell))

    @property
    def moment(self):
        """M* = F*ℓ1 [N·m]."""
        return self.force * self.length

    @property
    def flexural_stiffness(self):
        """EI = F*ℓ1²/3 [N·m²]."""
        return self.force * self.length**2 / 3.0

    def length_to_m(self, x):
        """Scaled length (ξ, s̃, δ, R̃*) → metres."""
        return _float(x) * self.length

    def length_from_m(self, metres):
        """Metres → scaled length."""
        return _float(metres) / self.length

    def force_to_kn(self, f):
        """Scaled force → kN."""
        return _float(f) * (self.force / 1e3)

    def force_from_kn(self, kn):
        """kN → scaled force F/F*."""
        return _float(kn) * 1e3 / self.force

    def moment_to_knm(self, m):
        """Scaled moment → kN·m."""
        return _float(m) * (self.moment / 1e3)

    def curvature_to_dls(self, kappa, course_length=COURSE_LENGTH):
        """Scaled curvature κ [rad per ℓ1] → degrees per `course_length` metres (°/30 m).

        κ/ℓ1 rad/m · course_length · 180/π; e.g. κ = 10⁻³ with ℓ1 = 3.66 m gives
        0.4696 °/30 m.
        """
        return _float(kappa) / self.length * (course_length * _DEG)

    def curvature_from_dls(self, dls, course_length=COURSE_LENGTH):
        """Degrees per `course_length` metres (°/30 m) → scaled curvature [rad per ℓ1]."""
        return _float(dls) * self.length / (course_length * _DEG)


class ScaledSetup(NamedTuple):
    """Result of `from_physical` (a pytree; unpacks as a 4-tuple).

    - `params`: the scaled `Params`.
    - `scales`: the `Scales` (ℓ1, F*) to map results back.
    - `rss_limit`: scaled actuator limit |F_RSS| ≤ limit / F*, or ``None``.
    - `rss_force`: the given RSS force(s) scaled, same shape, or ``None``.
    """

    params: Params
    scales: Scales
    rss_limit: Any
    rss_force: Any


def _check(x, name, unit, *, positive=True, allow_zero=False):
    v = _values(x)
    if v is None:
        return None
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} = {v.tolist()!r} {unit} is not finite")
    if positive:
        ok = v >= 0 if allow_zero else v > 0
        if not np.all(ok):
            rel = "≥ 0" if allow_zero else "> 0"
            raise ValueError(f"{name} = {v.tolist()!r} {unit} must be {rel}")
    return v


def _static_lengths(values, name):
    if values is None:
        return None
    if isinstance(values, jax.core.Tracer) or any(isinstance(v, jax.core.Tracer) for v in np.ravel(np.asarray(values, dtype=object))):
        raise ValueError(f"{name} fix the model's delays and must be concrete numbers, not traced values")
    try:
        out = tuple(float(v) for v in np.ravel(np.asarray(values, dtype=float)))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a sequence of numbers in metres") from e
    if not out:
        raise ValueError(f"{name} must hold at least one stabilizer")
    return out


def from_physical(
    *,
    segment_lengths: Sequence[float] | None = None,
    stabilizer_positions: Sequence[float] | None = None,
    rss_pad_distance: ArrayLike | None,
    flexural_stiffness: ArrayLike | None,
    weight_on_bit: ArrayLike | None,
    distributed_weight: ArrayLike | None = 0.0,
    clearance: ArrayLike | None = None,
    eta: ArrayLike | None = None,
    chi: ArrayLike | None = None,
    epsilon: ArrayLike | None = None,
    interface: Sequence[ArrayLike] | None = None,
    walk_deg: ArrayLike | None = None,
    flip_deg: ArrayLike | None = None,
    rss_limit_kn: ArrayLike | None = None,
    rss_force_kn: ArrayLike | None = None,
    tilt_limit_deg: ArrayLike | None = None,
    gauge_length: ArrayLike | None = None,
    gauge_clearance: ArrayLike | None = None,
) -> ScaledSetup:
    """Scaled model parameters from a BHA and bit described in SI units.

    Give the geometry either as `segment_lengths` or as `stabilizer_positions`, and
    the bit either as (`eta`, and `chi` or `epsilon`) or as `interface` = H1…H5.

    **Arguments** (all keyword-only):

    - `segment_lengths`: ``(ℓ1, …, ℓn)`` [m]: bit to stabilizer 1, then stabilizer
      to stabilizer; the last stabilizer is the ideal one. Gives λ_(k) = ℓ_k/ℓ1
      (λ_(1) = 1). Must be concrete (they fix the delays, hence static).
    - `stabilizer_positions`: alternatively the stabilizers' distances from the bit
      [m], strictly increasing.
    - `rss_pad_distance`: distance of the RSS pads from the bit [m], strictly
      between the bit and stabilizer 1; Δ = distance/ℓ1.
    - `flexural_stiffness`: EI [N·m²] > 0; F* = 3EI/ℓ1².
    - `weight_on_bit`: active weight on bit W [N] > 0 (total weight on bit minus
      the bluntness term G1); Π = W/F*.
    - `distributed_weight`: buoyed BHA weight per length w [N/m] ≥ 0; w̃ = wℓ1/F*.
    - `clearance`: radial clearance R* = hole radius − stabilizer radius [m] ≥ 0 of
      the non-ideal stabilizers 1…n−1 (scalar or one per stabilizer; required when
      n > 1, omit when n = 1); R̃* = R*/ℓ1.
    - `eta`: lateral steering resistance η > 0 (dimensionless); ηΠ = ηW/F*.
    - `chi`: angular steering resistance χ > 0 (dimensionless, seed (2.4.14)), or
      `epsilon` = χ/η > 0 directly.
    - `interface`: ``(H1, H2, H3, H4, H5)`` of the bit/rock law: H1, H2, H3 [N/m],
      H4, H5 [N·m/rad]; H1, H2, H4 > 0. Gives η, χ (see the module docstring) and
      walk ϖ = atan2(H3, H2), flip ς = atan2(H5, H4), so `walk_deg`/`flip_deg` must
      then be left out.
    - `walk_deg`, `flip_deg`: bit walk and flip angles in degrees, |·| < 90
      (default 0).
    - `rss_limit_kn`: optional actuator limit [kN] > 0 on the magnitude of the
      lateral RSS force; scaled as limit·10³/F*.
    - `rss_force_kn`: optional RSS force(s) [kN], shape ``(2,)`` or ``(N, 2)``
      (plane 2, plane 3), scaled by F*; checked against `rss_limit_kn`.
    - `tilt_limit_deg`: optional bit-tilt saturation ψ* [°] ≥ 0 (`Params.tilt_limit`,
      radians; an angle, so not scaled); or instead
    - `gauge_length`, `gauge_clearance`: the bit's gauge length L_g [m] > 0 and its
      radial gauge clearance c_g [m] ≥ 0 (hole radius minus gauge radius), giving
      ψ* = c_g/L_g (the tilt at which the back of the gauge meets the wall, small
      angles). Default: no saturation (model D).

    **Returns:** a `ScaledSetup` ``(params, scales, rss_limit, rss_force)``.

    Concrete bad values raise `ValueError` naming the argument; traced values
    (under `jit`, `vmap`, `grad`) pass through unchecked, and every `Params` leaf is
    computed with `jnp`, so the map is differentiable. Example, the seed's Table 3.1
    (benchmark): ``segment_lengths=(3.66, 3.66)``, ``rss_pad_distance=0.6``,
    ``flexural_stiffness=7.2e6``, ``distributed_weight=1.08e3`` give F* = 1.612·10³
    kN, w̃ = 2.451·10⁻³, R̃* = 2.73·10⁻⁴…2.73·10⁻³ for R* = 1…10 mm, an actuator limit
    of 16 kN scales to 9.92·10⁻³, and Δ = 0.6/3.66 = 0.1639 — the table prints 1/6
    (0.1667, which would be a 0.61 m pad distance); this function uses the numbers.
    The table's ηΠ ∈ [0.37, 0.837] for W ∈ [20, 45] kN implies η ≈ 30
    (ηΠ = 0.372, 0.837 with η = 30) and, with its ε = 0.1, χ = 3.
    """
    # -- geometry (static) -----------------------------------------------------------
    if (segment_lengths is None) == (stabilizer_positions is None):
        raise ValueError("give exactly one of segment_lengths or stabilizer_positions (metres)")
    if segment_lengths is not None:
        segs = _static_lengths(segment_lengths, "segment_lengths")
        for k, s in enumerate(segs, start=1):
            if not (math.isfinite(s) and s > 0):
                raise ValueError(f"segment length ℓ_{k} = {s!r} m must be a finite number > 0")
    else:
        pos = _static_lengths(stabilizer_positions, "stabilizer_positions")
        prev = 0.0
        for k, s in enumerate(pos, start=1):
            if not math.isfinite(s):
                raise ValueError(f"stabilizer {k} position {s!r} m is not finite")
            if not s > prev:
                where = "the bit" if k == 1 else f"stabilizer {k - 1} ({prev!r} m)"
                raise ValueError(
                    f"stabilizer positions must increase away from the bit: stabilizer {k} at "
                    f"{s!r} m is not beyond {where}"
                )
            prev = s
        segs = tuple(b - a for a, b in zip((0.0,) + pos[:-1], pos))
    ell1 = segs[0]
    lam = tuple(s / ell1 for s in segs)
    lam = (1.0,) + lam[1:]
    n = len(segs)

    # -- checks of concrete physical values -----------------------------------------
    d = _check(rss_pad_distance, "rss_pad_distance", "m")
    if d is not None and not np.all(d < ell1):
        raise ValueError(
            f"rss_pad_distance = {d.tolist()!r} m must lie between the bit and stabilizer 1 "
            f"(0 < distance < ℓ1 = {ell1!r} m)"
        )
    _check(flexural_stiffness, "flexural_stiffness EI", "N·m²")
    _check(weight_on_bit, "weight_on_bit W", "N")
    _check(distributed_weight, "distributed_weight w", "N/m", allow_zero=True)
    if n == 1:
        if clearance is not None and np.size(np.asarray(clearance, dtype=object)) != 0:
            raise ValueError("a BHA with one (ideal) stabilizer has no clearance: leave clearance out")
        clearance_m = ()
    else:
        if clearance is None:
            raise ValueError(
                f"clearance (metres) is required for the {n - 1} non-ideal stabilizer(s); "
                "0 makes a stabilizer ideal"
            )
        c = _check(clearance, "clearance R*", "m", allow_zero=True)
        if c is not None and not (c.ndim == 0 or c.shape == (n - 1,)):
            raise ValueError(
                f"clearance must be a scalar or one value per non-ideal stabilizer ({n - 1}), got shape {c.shape}"
            )
        clearance_m = clearance

    # -- bit / rock ------------------------------------------------------------------
    if interface is not None:
        if eta is not None or chi is not None or epsilon is not None:
            raise ValueError("give the bit either as interface=(H1, …, H5) or as eta with chi/epsilon, not both")
        if walk_deg is not None or flip_deg is not None:
            raise ValueError(
                "with interface=(H1, …, H5) the walk (atan2(H3, H2)) and flip (atan2(H5, H4)) follow "
                "from the law: leave walk_deg and flip_deg out"
            )
        if len(interface) != 5:
            raise ValueError(f"interface must be (H1, H2, H3, H4, H5), got {len(interface)} values")
        H1, H2, H3, H4, H5 = (_float(h) for h in interface)
        for name, h, unit in (("H1", H1, "N/m"), ("H2", H2, "N/m"), ("H4", H4, "N·m/rad")):
            _check(h, name, unit)
        for name, h, unit in (("H3", H3, "N/m"), ("H5", H5, "N·m/rad")):
            _check(h, name, unit, positive=False)
        lat = jnp.sqrt(H2 * H2 + H3 * H3)
        ang = jnp.sqrt(H4 * H4 + H5 * H5)
        eta_v = lat / H1
        eps_v = ang / (lat * ell1 * ell1)
        walk = jnp.arctan2(H3, H2)
        flip = jnp.arctan2(H5, H4)
    else:
        if eta is None:
            raise ValueError("give the bit as eta with chi or epsilon, or as interface=(H1, …, H5)")
        if (chi is None) == (epsilon is None):
            raise ValueError("give exactly one of chi (angular steering resistance) or epsilon = chi/eta")
        _check(eta, "eta η", "(dimensionless)")
        eta_v = _float(eta)
        if chi is not None:
            _check(chi, "chi χ", "(dimensionless)")
            eps_v = _float(chi) / eta_v
        else:
            _check(epsilon, "epsilon ε", "(dimensionless)")
            eps_v = _float(epsilon)
        for name, a in (("walk_deg", walk_deg), ("flip_deg", flip_deg)):
            v = _check(0.0 if a is None else a, name, "°", positive=False)
            if v is not None and not np.all(np.abs(v) < 90.0):
                raise ValueError(f"{name} = {v.tolist()!r}° must satisfy |{name}| < 90°")
        walk = jnp.deg2rad(_float(0.0 if walk_deg is None else walk_deg))
        flip = jnp.deg2rad(_float(0.0 if flip_deg is None else flip_deg))

    # -- bit-tilt saturation (an angle: not scaled) --------------------------------------
    tilt = None
    if tilt_limit_deg is not None:
        if gauge_length is not None or gauge_clearance is not None:
            raise ValueError("give tilt_limit_deg or gauge_length with gauge_clearance, not both")
        _check(tilt_limit_deg, "tilt_limit_deg ψ*", "°", allow_zero=True)
        tilt = jnp.deg2rad(_float(tilt_limit_deg))
    elif gauge_length is not None or gauge_clearance is not None:
        if gauge_length is None or gauge_clearance is None:
            raise ValueError("a tilt limit from the gauge needs both gauge_length and gauge_clearance (metres)")
        _check(gauge_length, "gauge_length", "m")
        _check(gauge_clearance, "gauge_clearance", "m", allow_zero=True)
        tilt = _float(gauge_clearance) / _float(gauge_length)

    # -- scaling ---------------------------------------------------------------------
    scales = Scales.from_stiffness(ell1, flexural_stiffness)
    Fs = scales.force
    params = Params(
        segments=lam,
        rss_position=_float(rss_pad_distance) / ell1,
        eta_pi=eta_v * _float(weight_on_bit) / Fs,
        epsilon=eps_v,
        walk=walk,
        flip=flip,
        weight=_float(distributed_weight) * ell1 / Fs,
        clearance=() if n == 1 else _float(clearance_m) / ell1,
        tilt_limit=tilt,
    )

    limit = None
    if rss_limit_kn is not None:
        _check(rss_limit_kn, "rss_limit_kn", "kN")
        limit = scales.force_from_kn(rss_limit_kn)
    force = None
    if rss_force_kn is not None:
        fv = _check(rss_force_kn, "rss_force_kn", "kN", positive=False)
        if fv is not None:
            if fv.ndim not in (1, 2) or fv.shape[-1] != 2:
                raise ValueError(f"rss_force_kn must have shape (2,) or (N, 2) (plane 2, plane 3), got {fv.shape}")
            lv = _values(rss_limit_kn) if rss_limit_kn is not None else None
            if lv is not None:
                mag = np.hypot(fv[..., 0], fv[..., 1])
                if np.any(mag > float(lv) * (1 + 1e-12)):
                    raise ValueError(
                        f"RSS force magnitude {float(mag.max()):.6g} kN exceeds the actuator limit {float(lv):.6g} kN"
                    )
        force = scales.force_from_kn(rss_force_kn)
    return ScaledSetup(params, scales, limit, force)


class FieldTrajectory(NamedTuple):
    """A simulated hole in field units, at the trajectory's grid points.

    - `md`: measured depth [m]; `tvd`, `north`, `east`: centreline [m] (`well_path`).
    - `inclination`, `azimuth`: hole direction at the bit [°] (azimuth in [0, 360);
      it is `azimuth0_deg` where the hole is exactly vertical).
    - `build_rate`, `turn_rate`: d(inclination)/dMD and d(azimuth)/dMD [°/30 m];
      `dls`: dogleg severity, the rate of change of the hole tangent [°/30 m].
    - `bit_inclination`, `bit_azimuth`: bit axis direction [°].
    - `bit_tilt`: ``(T, 2)`` ψ = θ0 − Θ0 [°] (plane 2, plane 3).
    - `contact_force`: ``(T, n−1, 2)`` wall force on the non-ideal stabilizers [kN];
      `stabilizer_offset`: ``(T, n−1, 2)`` [m].
    - `bit_force`, `ideal_force`, `rss_force`: ``(T, 2)`` [kN]; `bit_moment`:
      ``(T, 2)`` [kN·m].
    """

    md: Any
    tvd: Any
    north: Any
    east: Any
    inclination: Any
    azimuth: Any
    build_rate: Any
    turn_rate: Any
    dls: Any
    bit_inclination: Any
    bit_azimuth: Any
    bit_tilt: Any
    contact_force: Any
    stabilizer_offset: Any
    bit_force: Any
    ideal_force: Any
    rss_force: Any
    bit_moment: Any


def _derivative(f, x):
    """df/dx on a grid along axis 0: central inside, one-sided at the ends."""
    if f.shape[0] < 2:
        return jnp.zeros_like(f)
    fwd = (f[1:] - f[:-1]) / (x[1:] - x[:-1])
    if f.shape[0] == 2:
        return jnp.concatenate([fwd, fwd])
    mid = (f[2:] - f[:-2]) / (x[2:] - x[:-2])
    return jnp.concatenate([fwd[:1], mid, fwd[-1:]])


def _turn_rate_of(tangent, md):
    """Dogleg rate |dt/ds| [rad per MD unit] from the angles between neighbours."""
    T = tangent.shape[0]
    if T < 2:
        return jnp.zeros((T,), tangent.dtype)
    one = _angle_between(tangent[:-1], tangent[1:]) / jnp.diff(md)
    if T == 2:
        return jnp.concatenate([one, one])
    mid = _angle_between(tangent[:-2], tangent[2:]) / (md[2:] - md[:-2])
    return jnp.concatenate([one[:1], mid, one[-1:]])


def to_field(traj: TrajectoryBase, scales: Scales, azimuth0_deg: ArrayLike = 0.0,
             course_length: ArrayLike = COURSE_LENGTH) -> FieldTrajectory:
    """A `Trajectory` in field units (metres, degrees, °/30 m, kN).

    **Arguments:**

    - `traj`: a `Trajectory` from `simulate`, or an `ExactTrajectory`
      (``kinematics="exact"``: its exact path and true azimuths; `azimuth0_deg` must be 0).
    - `scales`: the run's `Scales` (from `from_physical` or `Scales.from_stiffness`).
    - `azimuth0_deg`: azimuth of the model's plane 2 (reference azimuth), degrees.
    - `course_length`: course length of the rates [m] (30 for °/30 m).

    **Returns:** a `FieldTrajectory`. Directions use the mapping of
    `direction_to_tangent` (regular at vertical). Rates are finite differences on
    the grid (central, one-sided at the ends); where the RSS force jumps the hole
    direction jumps (a kink), which shows as a one-cell spike in the rates. The turn
    rate uses the unwrapped azimuth and is ill-conditioned in near-vertical hole.
    Jittable and differentiable.
    """
    traj._check_azimuth0(azimuth0_deg)
    return _to_field(traj, scales, _float(azimuth0_deg), _float(course_length))


@jax.jit
def _to_field(traj, scales, azimuth0_deg, course_length):
    az0 = jnp.deg2rad(azimuth0_deg)
    path = well_path(traj, scales, azimuth0_deg=azimuth0_deg)
    md = path.md
    inc, azi = tangent_to_angles(path.tangent, az0)
    bt = traj._bit_tangent(az0)
    binc, bazi = tangent_to_angles(bt, az0)
    per = course_length * _DEG
    build = _derivative(inc, md) * per
    turn = _derivative(jnp.unwrap(azi), md) * per
    dls = _turn_rate_of(path.tangent, md) * per
    kn = lambda f: scales.force_to_kn(f)  # noqa: E731
    return FieldTrajectory(
        md=md,
        tvd=path.tvd,
        north=path.north,
        east=path.east,
        inclination=inc * _DEG,
        azimuth=azi * _DEG,
        build_rate=build,
        turn_rate=turn,
        dls=dls,
        bit_inclination=binc * _DEG,
        bit_azimuth=bazi * _DEG,
        bit_tilt=_float(traj.bit_tilt) * _DEG,
        contact_force=kn(traj.contact_force),
        stabilizer_offset=scales.length_to_m(traj.stabilizer_offset),
        bit_force=kn(traj.bit_force),
        ideal_force=kn(traj.ideal_force),
        rss_force=kn(traj.rss_force),
        bit_moment=scales.moment_to_knm(traj.bit_moment),
    )
