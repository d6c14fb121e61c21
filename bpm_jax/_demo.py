"""The main job: the seed's step responses (§3.1–3.2), written as PNG and CSV."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import jax
import numpy as np

from ._actuation import rss_step
from ._compile import jit
from ._params import Params
from ._rollout import simulate

# Scenario values as chosen here (the seed's text and Table 3.1 disagree; see
# MODEL-NOTES): benchmark BHA λ = (1, 1), Δ = 1/6, ε = 0.1, w̃ = 2.45e-3,
# R̃* = 0.01 as in the text of §3.1, step 2e-2 in plane 2 at ξ = 1.
STEP_AT = 1.0
STEP_FORCE = (2e-2, 0.0)
CLEARANCE = 1e-2
ETA_PIS = (0.5, 0.2, 0.05)
CLEARANCES_32 = (0.0, 1e-3, 1.5e-3, 2e-3)
FORCE_32 = (0.7e-3, 0.7e-3)
ETA_PI_32 = 0.2  # the seed does not say; 0.2 shows every clearance touching the wall


def benchmark_params(eta_pi, clearance=CLEARANCE, weight=2.45e-3, walk=0.0, flip=0.0) -> Params:
    """The seed's two-stabilizer benchmark BHA (λ = (1, 1), Δ = 1/6, ε = 0.1)."""
    return Params(segments=(1.0, 1.0), rss_position=1.0 / 6.0, eta_pi=eta_pi, epsilon=0.1,
                  walk=walk, flip=flip, weight=weight, clearance=clearance)


def _write_csv(path: Path, rows: list[dict], header_comment: str) -> Path:
    """CSV with a ``# comment`` first line, then a header row from the row keys."""
    with open(path, "w", newline="") as fh:
        fh.write(f"# {header_comment}\n")
        w = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    return path


def _save(fig, rows, out: Path, stem: str, comment: str) -> list[Path]:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    png, csv_path = out / f"{stem}.png", out / f"{stem}.csv"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    _write_csv(csv_path, rows, comment + "; scaled units")
    return [png, csv_path]


def _rows(tr, **tags) -> list[dict]:
    """CSV rows (one per grid point) of a trajectory, prefixed by scenario tags."""
    cols = dict(
        xi=tr.xi, hole_inclination=tr.hole_inclination, hole_azimuth_arc=tr.hole_azimuth_arc,
        bit_inclination=tr.bit_inclination, bit_azimuth_arc=tr.bit_azimuth_arc,
        contact_force_2=tr.contact_force[:, 0, 0], contact_force_3=tr.contact_force[:, 0, 1],
        bit_tilt_2=tr.bit_tilt[:, 0], bit_tilt_3=tr.bit_tilt[:, 1], ncp_residual=tr.ncp_residual,
    )
    cols = {k: np.asarray(v) for k, v in cols.items()}
    return [dict(tags, **{k: f"{v[j]:.10e}" for k, v in cols.items()}) for j in range(len(cols["xi"]))]


MAP_WALK, MAP_FLIP = 0.3, 0.1  # rad: with walk and flip the sliding stabilizer moves the onset
MAP_FORCE = (2e-2, 5e-3)


def stability_map_demo(out: Path, shape=(16, 10), n_boundary: int = 6, length: float = 50.0,
                       steps_per_unit: int = 25) -> list[Path]:
    """A small (ηΠ, R̃*) stability map of the benchmark BHA with bit walk and flip:
    the nonlinear sweep's growth rate with the ideal, free and steady-contact
    linear boundaries over it; writes ``stability_map.png/.csv``."""
    from . import plot
    from ._stability import linear_boundaries
    from ._sweep import sweep

    p = benchmark_params(0.2, weight=0.0, walk=MAP_WALK, flip=MAP_FLIP)
    e = np.linspace(0.1, 0.3, shape[0])
    R = np.linspace(0.0, 0.05, shape[1])
    res = sweep(p, rss_step(STEP_AT, MAP_FORCE), length, steps_per_unit, grid={"eta_pi": e, "clearance": R},
                window=length / 4)
    b = linear_boundaries(p, MAP_FORCE, np.linspace(0.0, 0.05, n_boundary), eta_pi_range=(0.05, 1.0), n=24)
    fig = plot.stability_map(res, boundaries=b)
    fig.axes[0].set_title(f"growth rate after a step F̃ = {MAP_FORCE}; ϖ = {MAP_WALK}, ς = {MAP_FLIP} rad, "
                          f"ξ ≤ {length:g}", fontsize=9)
    rows = [dict(eta_pi=f"{res.cases['eta_pi'][i, j]:.6g}", clearance=f"{res.cases['clearance'][i, j, 0]:.6g}",
                 growth_rate=f"{res.growth_rate[i, j]:.6e}", status=res.status_names()[i, j],
                 curvature_2=f"{res.curvature[i, j, 0]:.6e}", curvature_3=f"{res.curvature[i, j, 1]:.6e}",
                 contact_fraction=f"{res.contact_fraction[i, j, 0]:.4f}",
                 max_contact_force=f"{res.max_contact_force[i, j, 0]:.6e}")
            for i in range(shape[0]) for j in range(shape[1])]
    comment = (f"bpm_jax stability map; ideal eta_pi* = {b['ideal']:.6g}, free: "
               f"{'none' if b['free'] != b['free'] else format(b['free'], '.6g')}, steady eta_pi*(R) = "
               + ", ".join(f"{c:g}:{v:.6g}" for c, v in zip(*b["steady"])))
    return _save(fig, rows, out, "stability_map", comment)


def run_demo(out_dir: str | os.PathLike = "bpm_out", steps_per_unit: int = 100, length: float = 10.0,
             map_shape=(16, 10), map_boundary_points: int = 6):
    """Simulate the step responses and a small stability map; write
    ``step_response``, ``clearance_effect`` and ``stability_map`` (``.png`` and
    ``.csv``) into `out_dir`. Returns the written paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sim = jit(lambda p, r: simulate(p, r, length, steps_per_unit))
    rss = rss_step(STEP_AT, STEP_FORCE)
    rows = []
    fig, axes = plt.subplots(len(ETA_PIS), 3, figsize=(13, 8.5), sharex=True)
    for r, ep in enumerate(ETA_PIS):
        tr = jax.device_get(sim(benchmark_params(ep), rss))
        xi = np.asarray(tr.xi)
        ax = axes[r]
        ax[0].plot(xi, tr.hole_inclination, label="Θ0 (hole)")
        ax[0].plot(xi, tr.bit_inclination, "--", label="θ0 (bit)")
        ax[0].set_ylabel(f"ηΠ = {ep}\nangle [rad]")
        ax[1].plot(xi, tr.contact_force[:, 0, 0], color="C3")
        ax[1].set_ylabel("F̃_1,2")
        ax[2].plot(xi, tr.bit_tilt[:, 0], color="C2")
        ax[2].set_ylabel("bit tilt ψ2 [rad]")
        rows += _rows(tr, eta_pi=ep)
    axes[0, 0].legend(loc="upper left")
    for a in axes[-1]:
        a.set_xlabel("ξ = L/ℓ1")
    fig.suptitle(f"Step in F̃_RSS,2 = {STEP_FORCE[0]} at ξ = {STEP_AT}; λ = (1, 1), Δ = 1/6, ε = 0.1, "
                 f"w̃ = 2.45e-3, R̃* = {CLEARANCE} (seed Fig. 3.1.1)")
    written = _save(fig, rows, out, "step_response", f"bpm_jax step response; steps_per_unit={steps_per_unit}")

    rows = []
    rss32 = rss_step(STEP_AT, FORCE_32)
    sim32 = jit(lambda p, r: simulate(p, r, 2 * length, steps_per_unit))
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for R in CLEARANCES_32:
        tr = jax.device_get(sim32(benchmark_params(ETA_PI_32, clearance=R), rss32))
        xi = np.asarray(tr.xi)
        axes[0].plot(xi, tr.hole_inclination, label=f"R̃* = {R:g}")
        axes[1].plot(xi, tr.bit_tilt[:, 0])
        axes[2].plot(xi, np.hypot(tr.contact_force[:, 0, 0], tr.contact_force[:, 0, 1]))
        rows += _rows(tr, clearance=R)
    axes[0].set_ylabel("Θ0 [rad]")
    axes[1].set_ylabel("ψ2 [rad]")
    axes[2].set_ylabel("|F̃_1|")
    axes[0].legend()
    for a in axes:
        a.set_xlabel("ξ")
    fig.suptitle(f"Clearance effect, step F̃_RSS,2 = F̃_RSS,3 = 7e-4 at ξ = 1, ηΠ = {ETA_PI_32} (seed Fig. 3.2.1)")
    written += _save(fig, rows, out, "clearance_effect", f"bpm_jax clearance effect; steps_per_unit={steps_per_unit}")
    written += stability_map_demo(out, map_shape, map_boundary_points)
    return written
