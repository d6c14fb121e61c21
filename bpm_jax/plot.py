"""Figures (matplotlib): step responses, stability maps, well paths, planning results.

Every function returns the `matplotlib.figure.Figure` it drew on and accepts an
optional `ax` (an Axes, or a sequence of Axes where a figure has several panels) to
draw into an existing layout. Import cost stays with the caller: matplotlib is
imported when a function is called.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["step_response", "stability_map", "well_path", "planning", "spiral", "lateral_deviation", "onset_curve",
           "limit_cycle"]


def _axes(ax, n, figsize, **kw):
    import matplotlib.pyplot as plt

    if ax is None:
        fig, axes = plt.subplots(1, n, figsize=figsize, **kw)
        axes = np.atleast_1d(axes)
        return fig, list(axes)
    axes = list(np.atleast_1d(ax))
    if len(axes) != n:
        raise ValueError(f"this figure needs {n} Axes, got {len(axes)}")
    return axes[0].figure, axes


def step_response(traj, *, ax=None, label: str | None = None, planes: Sequence[int] = (0,), stabilizer: int = 0):
    """Seed-style step-response panels: hole Θ0 and bit θ0 directions, the wall
    force on non-ideal stabilizer `stabilizer`, and the bit tilt ψ, against ξ.

    `planes`: 0 = plane 2 (inclination), 1 = plane 3 (azimuthal arc). `ax`: three
    Axes. Call repeatedly with the same `ax` to overlay cases (`label` names them).
    """
    fig, (a0, a1, a2) = _axes(ax, 3, (13, 3.6))
    xi = np.asarray(traj.xi)
    hole, bit = np.asarray(traj.hole_direction), np.asarray(traj.bit_direction)
    tilt, F = np.asarray(traj.bit_tilt), np.asarray(traj.contact_force)
    names = ("2", "3")
    for pl in planes:
        tag = f"{label} " if label else ""
        (line,) = a0.plot(xi, hole[:, pl], label=f"{tag}Θ0,{names[pl]} (hole)")
        a0.plot(xi, bit[:, pl], "--", color=line.get_color(), label=f"{tag}θ0,{names[pl]} (bit)")
        if F.shape[1] > stabilizer:
            a1.plot(xi, F[:, stabilizer, pl], color=line.get_color(), label=f"{tag}F̃{stabilizer + 1},{names[pl]}")
        a2.plot(xi, tilt[:, pl], color=line.get_color(), label=f"{tag}ψ{names[pl]}")
    a0.set_ylabel("direction [rad]")
    a1.set_ylabel("wall force (scaled)")
    a2.set_ylabel("bit tilt ψ [rad]")
    for a in (a0, a1, a2):
        a.set_xlabel("ξ = L/ℓ1")
        a.grid(alpha=0.3)
    a0.legend(fontsize=7)
    return fig


def stability_map(result, *, metric: str = "growth_rate", boundaries: Mapping[str, Any] | None = None,
                  x: str = "eta_pi", y: str = "clearance", ax=None, vmax: float | None = None, cmap: str = "RdBu_r"):
    """Heatmap of a sweep metric over a 2-D (ηΠ, R̃*) grid, linear boundaries on top.

    **Arguments:**

    - `result`: a `SweepResult` from ``sweep(..., grid={x: ..., y: ...})`` (either
      order); `y` = "clearance" uses the first stabilizer's clearance.
    - `metric`: a `SweepResult` field of the grid's shape (default growth rate, with
      a diverging colour scale centred on 0: blue decays, red grows). Cases that
      blew up are drawn at the top of the scale and hatched.
    - `boundaries`: ``{label: ηΠ*}`` for a vertical line (NaN: "none in range"), or
      ``{label: (R̃* values, ηΠ* values)}`` for a curve; `linear_boundaries` makes
      the ideal, free and steady-contact set.
    """
    import matplotlib.pyplot as plt

    fig, (a,) = _axes(ax, 1, (7.5, 5.2))
    cx, cy = np.asarray(result.cases[x]), np.asarray(result.cases[y])
    if cy.ndim == 3:
        cy = cy[..., 0]
    Z = np.asarray(getattr(result, metric), dtype=float)
    if Z.shape != cx.shape or cx.ndim != 2:
        raise ValueError(f"stability_map needs a 2-D grid sweep and a per-case metric; got {metric} of shape {Z.shape}")
    if np.allclose(cx, cx[:1]):  # x varies along axis 1: transpose to (x, y)
        cx, cy, Z = cx.T, cy.T, Z.T
        blew = np.asarray(result.blew_up).T
    else:
        blew = np.asarray(result.blew_up)
    xs, ys = cx[:, 0], cy[0, :]
    diverging = metric == "growth_rate"
    finite = Z[~blew] if (~blew).any() else np.zeros(1)
    top = vmax if vmax is not None else (np.nanmax(np.abs(finite)) if diverging else np.nanmax(finite))
    top = top if top > 0 else 1.0
    Zp = np.where(blew, top, Z)
    kw = dict(vmin=-top, vmax=top) if diverging else dict(vmin=np.nanmin(finite), vmax=top)
    mesh = a.pcolormesh(xs, ys, Zp.T, shading="nearest", cmap=cmap if diverging else "viridis", **kw)
    if blew.any():
        a.contourf(xs, ys, blew.T.astype(float), levels=[0.5, 1.5], hatches=["xx"], colors="none")
    cb = fig.colorbar(mesh, ax=a)
    cb.set_label(_METRIC_LABELS.get(metric, metric))
    styles = iter(["-", "--", ":", "-."])
    handles = []
    for label, val in (boundaries or {}).items():
        ls = next(styles, "-")
        if np.ndim(val) == 0:
            if np.isfinite(val):
                handles.append(a.axvline(float(val), color="k", ls=ls, lw=1.6, label=f"{label}: ηΠ* = {val:.4g}"))
            else:
                handles.append(plt.Line2D([], [], color="k", ls=ls, label=f"{label}: no onset in range"))
        else:
            r, e = (np.asarray(v, dtype=float) for v in val)
            handles.extend(a.plot(e, r, color="k", ls=ls, lw=1.8, marker=".", ms=3, label=f"{label}"))
    if handles:
        a.legend(handles=handles, fontsize=8, loc="upper right", framealpha=0.85)
    a.set_xlim(xs.min(), xs.max())
    a.set_ylim(ys.min(), ys.max())
    a.set_xlabel(_AXIS_LABELS.get(x, x))
    a.set_ylabel(_AXIS_LABELS.get(y, y))
    return fig


_METRIC_LABELS = {
    "growth_rate": "growth rate [1/ℓ1]",
    "curvature_amplitude": "dogleg oscillation amplitude [rad/ℓ1]",
    "pitch": "pitch [ℓ1]",
    "spiral_radius": "spiral radius [ℓ1]",
    "circularity": "circularity (1 spiral, 0 rippling)",
    "amplitude": "bit-tilt amplitude [rad]",
}
_AXIS_LABELS = {"eta_pi": "ηΠ", "clearance": "clearance R̃*", "tilt_limit": "tilt limit ψ* [rad]"}


def well_path(path, *, ax=None, label: str | None = None, units: str = "m"):
    """The 3D hole centreline with its plan view and vertical section.

    `path`: a `WellPath` (`bpm.well_path`) or a `Survey` (north, east, tvd).
    `ax`: a 3D Axes, then the plan-view and vertical-section Axes.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        fig = plt.figure(figsize=(14, 4.6))
        axes = [fig.add_subplot(1, 3, 1, projection="3d"), fig.add_subplot(1, 3, 2), fig.add_subplot(1, 3, 3)]
    else:
        fig, axes = _axes(ax, 3, None)
    a3, ap, av = axes
    N, E, V = (np.asarray(getattr(path, k), dtype=float) for k in ("north", "east", "tvd"))
    a3.plot(E, N, V, label=label)
    if hasattr(a3, "invert_zaxis"):
        a3.invert_zaxis()
    a3.set_xlabel(f"east [{units}]")
    a3.set_ylabel(f"north [{units}]")
    a3.set_zlabel(f"TVD [{units}]")
    ap.plot(E, N, label=label)
    ap.set_xlabel(f"east [{units}]")
    ap.set_ylabel(f"north [{units}]")
    ap.set_title("plan view")
    ap.set_aspect("equal", adjustable="datalim")
    # vertical section along the azimuth from the start to the end point
    d = np.array([N[-1] - N[0], E[-1] - E[0]])
    u = d / np.linalg.norm(d) if np.linalg.norm(d) > 0 else np.array([1.0, 0.0])
    vs = (N - N[0]) * u[0] + (E - E[0]) * u[1]
    av.plot(vs, V, label=label)
    av.invert_yaxis()
    av.set_xlabel(f"vertical section [{units}] (azimuth {np.degrees(np.arctan2(u[1], u[0])) % 360:.1f}°)")
    av.set_ylabel(f"TVD [{units}]")
    for a in (ap, av):
        a.grid(alpha=0.3)
    if label:
        ap.legend(fontsize=8)
    return fig


def planning(result, target=None, *, ax=None, limit: float | None = None):
    """RSS planning result: target vs achieved hole direction, and the force schedule.

    `result`: an object with `trajectory` (a `Trajectory`) and `schedule` (an
    `RssSchedule`), e.g. from `bpm.plan_rss`; `target`: ``(xi, direction (T, 2))``
    to draw; `limit`: actuator limit drawn as dashed lines.
    """
    fig, (a0, a1) = _axes(ax, 2, (12, 4))
    tr = result.trajectory
    xi = np.asarray(tr.xi)
    d = np.asarray(tr.hole_direction)
    for pl, name in enumerate(("Θ0,2 (inclination)", "Θ0,3 (azimuthal arc)")):
        (line,) = a0.plot(xi, d[:, pl], label=f"achieved {name}")
        if target is not None:
            tx, td = (np.asarray(v) for v in target)
            a0.plot(tx, td[:, pl] if td.ndim == 2 else td, "o" if tx.size < 60 else "--", ms=3,
                    color=line.get_color(), alpha=0.7, label=f"target {name}")
    a0.set_xlabel("ξ")
    a0.set_ylabel("direction [rad]")
    a0.legend(fontsize=7)
    sch = result.schedule
    breaks = np.concatenate([[xi[0]], np.asarray(sch.breaks, dtype=float), [xi[-1]]])
    forces = np.asarray(sch.forces, dtype=float)
    for pl in range(2):
        a1.step(breaks, np.concatenate([forces[:, pl], forces[-1:, pl]]), where="post", label=f"F̃_RSS,{pl + 2}")
    if limit is not None:
        for s in (-1, 1):
            a1.axhline(s * limit, color="k", ls="--", lw=1)
    a1.set_xlabel("ξ")
    a1.set_ylabel("RSS force (scaled)")
    a1.legend(fontsize=7)
    for a in (a0, a1):
        a.grid(alpha=0.3)
    return fig


def lateral_deviation(traj, start: float | None = None, stop: float | None = None):
    """Lateral displacement of the hole axis about its mean path, per plane.

    Integrates the hole direction Θ0 along ξ (trapezoids; the lateral offsets are
    small-angle arcs, ℓ1 units) over ``[start, stop]`` (default: the last quarter)
    and removes a (Hann-weighted) least-squares quadratic in ξ per plane (the
    constant-curvature mean path), leaving the oscillation: a circle in the end
    view for a spiral, a line for planar rippling. Use a window of several
    periods. Returns ``(xi, deviation (T, 2))``, plane 2 (high side) then plane 3
    (right).
    """
    xi = np.asarray(traj.xi, dtype=float)
    d = np.asarray(traj.hole_direction, dtype=float)
    lo = xi[0] + 0.75 * (xi[-1] - xi[0]) if start is None else float(start)
    hi = xi[-1] if stop is None else float(stop)
    sel = (xi >= lo) & (xi <= hi)
    if sel.sum() < 4:
        raise ValueError(f"the window [{lo}, {hi}] holds fewer than 4 samples")
    x, th = xi[sel], d[sel]
    pos = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (th[1:] + th[:-1]) * np.diff(x)[:, None], axis=0)])
    t = x - x.mean()
    V = np.stack([np.ones_like(t), t, t * t], axis=1)
    # a Hann-weighted fit: a plain one leaks the oscillation into the polynomial
    # (several % near the window ends); the taper makes the leak negligible
    sw = np.sqrt(np.sin(np.pi * (x - x[0]) / (x[-1] - x[0])) ** 2 + 1e-3)[:, None]
    coef, *_ = np.linalg.lstsq(V * sw, pos * sw, rcond=None)
    return x, pos - V @ coef


def spiral(traj, *, start: float | None = None, stop: float | None = None, scales=None, ax=None,
           label: str | None = None):
    """The borehole spiral: the hole axis about its mean path, in 3D and end view.

    `traj`: a `Trajectory`; the window ``[start, stop]`` in ξ (default: its last
    quarter, after the transient). See `lateral_deviation`. With `scales` (a
    `Scales`), distance is in metres along the hole and the deviation in mm;
    otherwise in ℓ1 units. `ax`: a 3D Axes and a 2D Axes.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        fig = plt.figure(figsize=(12, 4.8))
        axes = [fig.add_subplot(1, 2, 1, projection="3d"), fig.add_subplot(1, 2, 2)]
    else:
        fig, axes = _axes(ax, 2, None)
    a3, ae = axes
    x, dev = lateral_deviation(traj, start, stop)
    if scales is not None:
        ell = float(np.asarray(scales.length))
        x, dev, ux, ud = x * ell, dev * ell * 1e3, "m", "mm"
    else:
        ux, ud = "ℓ1", "ℓ1"
    a3.plot(x, dev[:, 1], dev[:, 0], lw=1.0, label=label)
    a3.set_xlabel(f"along hole [{ux}]")
    a3.set_ylabel(f"right (plane 3) [{ud}]")
    a3.set_zlabel(f"high side (plane 2) [{ud}]")
    ae.plot(dev[:, 1], dev[:, 0], lw=1.0, label=label)
    ae.set_xlabel(f"right (plane 3) [{ud}]")
    ae.set_ylabel(f"high side (plane 2) [{ud}]")
    ae.set_title("end view (looking down the hole)")
    ae.set_aspect("equal", adjustable="datalim")
    ae.grid(alpha=0.3)
    if label:
        ae.legend(fontsize=8)
    return fig


_ANGLES = ("walk", "flip", "clearance_angle")
_LABELS = {"walk": "bit walk ϖ [°]", "flip": "bit flip ς [°]", "epsilon": "ε = χ/η", "rss_position": "Δ",
           "weight": "w̃", "clearance": "clearance R̃*", "tilt_limit": "tilt limit ψ* [rad]",
           "clearance_minor": "minor semi-axis b̃", "clearance_angle": "ellipse angle [°]"}


def onset_curve(curves, *, ax=None, pitch: bool = True, labels: Sequence[str] | None = None):
    """ηΠ* against a parameter (the classic directional-instability picture).

    `curves`: one `OnsetCurve` (from `bpm_jax.onset_curve`) or a sequence of them
    (e.g. against walk and against flip, drawn on the same axes when they vary the
    same kind of quantity). Above a curve the BHA is linearly stable; below it the
    borehole ripples or spirals. With `pitch`, a second panel shows the pitch 2π/ω
    (units of ℓ1) of the neutral oscillation at the onset. Angles are drawn in
    degrees. Values without an onset in the scanned range are gaps. `ax`: one or
    two Axes.
    """
    curves = [curves] if hasattr(curves, "eta_pi") else list(curves)
    if not curves:
        raise ValueError("onset_curve needs at least one OnsetCurve")
    fig, axes = _axes(ax, 2 if pitch else 1, (11, 4) if pitch else (6, 4))
    labels = list(labels) if labels is not None else [
        f"against {c.parameter} ({c.contact})" for c in curves]
    for c, lab in zip(curves, labels):
        x = c.degrees if c.parameter in _ANGLES else np.asarray(c.values)
        (line,) = axes[0].plot(x, c.eta_pi, "o-", ms=3, label=lab)
        axes[0].fill_between(x, 0, c.eta_pi, color=line.get_color(), alpha=0.08)
        if pitch:
            axes[1].plot(x, c.pitch, "o-", ms=3, color=line.get_color(), label=lab)
    names = {c.parameter for c in curves}
    xlabel = _LABELS.get(curves[0].parameter, curves[0].parameter) if len(names) == 1 else "angle [°]"
    axes[0].set_ylabel("onset ηΠ*  (unstable below)")
    axes[0].set_ylim(bottom=0)
    if pitch:
        axes[1].set_ylabel("pitch 2π/ω at the onset [ℓ1]")
    for a in axes:
        a.set_xlabel(xlabel)
        a.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return fig


def limit_cycle(branch, *, ax=None, scales=None, mark: float | None = None, waves=None, simulated=None):
    """The bifurcation diagram of the saturated spirals: dogleg amplitude and pitch
    against ηΠ.

    - `branch`: the rotating waves born at the onset, from `bpm_jax.spiral_branch`;
      drawn solid where stable and dashed where unstable (`RotatingWave.stable`);
    - `waves` (optional): `bpm_jax.rotating_waves` vmapped over ηΠ (fields of shape
      ``(n_eta, max_waves)``): every coexisting spiral as a marker, filled when stable
      and open when unstable, coloured by its sense;
    - `simulated` (optional): long simulations as dots, a mapping with ``eta_pi``,
      ``curvature_amplitude`` and ``pitch`` (e.g. those of a `bpm_jax.sweep` over ηΠ);
    - the onset ηΠ* (where the branch is born with a = 0) as a dashed line and `mark`
      (e.g. the scenario's ηΠ) as a dotted one.

    With `scales` (`bpm_jax.Scales`) the dogleg is in °/30 m and the pitch in metres,
    else in rad/ℓ1 and ℓ1. `ax`: two Axes."""
    ell = None if scales is None else float(scales.length)

    def conv(kap, pitch):
        kap, pitch = np.asarray(kap, dtype=float), np.asarray(pitch, dtype=float)
        return (kap, pitch) if ell is None else (np.degrees(kap / ell) * 30.0, pitch * ell)

    eta = np.asarray(branch.eta_pi)
    kap, pitch = conv(branch.curvature_amplitude, branch.pitch)
    stable = np.ones(eta.shape, bool) if branch.stable is None else np.asarray(branch.stable, bool)
    fig, axes = _axes(ax, 2, (11, 4))
    for a, v in zip(axes, (kap, pitch)):
        a.plot(eta, np.where(stable, v, np.nan), "-", color="C0", lw=1.6, label="onset branch, stable")
        if not np.all(stable):
            a.plot(eta, np.where(stable, np.nan, v), "--", color="C0", lw=1.2, label="onset branch, unstable")
    if waves is not None:
        from ._limit_cycle import WAVE_STATUS

        names = np.asarray(WAVE_STATUS)[np.asarray(waves.status)]
        ok = names == "spiral"
        we = np.broadcast_to(np.asarray(waves.eta_pi)[..., None] if np.ndim(waves.eta_pi) < np.ndim(waves.status)
                             else np.asarray(waves.eta_pi), ok.shape)
        wk, wp = conv(waves.curvature_amplitude, waves.pitch)
        ws, wsense = np.asarray(waves.stable, bool), np.asarray(waves.sense)
        for sense, colour, word in ((1.0, "C1", "+"), (-1.0, "C2", "−")):
            for st, face, kind in ((True, colour, "stable"), (False, "none", "unstable")):
                m = ok & (ws == st) & (wsense == sense)
                if np.any(m):
                    for a, v in zip(axes, (wk, wp)):
                        a.plot(we[m], v[m], "o", ms=4.5, mfc=face, mec=colour, ls="none",
                               label=f"rotating wave, sense {word}, {kind}")
    if simulated is not None:
        sk, sp = conv(simulated["curvature_amplitude"], simulated["pitch"])
        se = np.asarray(simulated["eta_pi"], dtype=float)
        for a, v in zip(axes, (sk, sp)):
            a.plot(se, v, "kx", ms=6, ls="none", label="simulate (settled run)")
    onset = np.asarray(branch.onset).ravel()
    for a in axes:
        if onset.size and np.isfinite(onset[0]):
            a.axvline(onset[0], ls="--", color="k", lw=0.8, label=f"onset ηΠ* = {onset[0]:.4g}")
        if mark is not None:
            a.axvline(mark, ls=":", color="C3", lw=1.0, label=f"ηΠ = {mark:.4g}")
        a.set_xlabel("ηΠ")
        a.grid(alpha=0.3)
    axes[0].set_ylim(bottom=0)
    axes[0].set_ylabel("dogleg amplitude [°/30 m]" if scales is not None else "dogleg amplitude [rad/ℓ1]")
    axes[1].set_ylabel("pitch [m]" if scales is not None else "pitch [ℓ1]")
    axes[0].legend(fontsize=7, loc="best")
    return fig
