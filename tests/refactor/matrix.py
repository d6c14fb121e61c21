"""Outputs of the pre-refactor code paths for the "one core" refactor (issue 14).

`python -m tests.refactor.matrix write` (run at the commit before the refactor)
stores them in ``reference.npz``; `test_matrix.py` recomputes them with the
current code and compares. Both the file and this module go once the refactor
is done. Only the public API is used, so the same script runs on both sides.
"""

from __future__ import annotations

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

import bpm_jax as bpm

HERE = os.path.dirname(__file__)
REFERENCE = os.path.join(HERE, "reference")  # one .npz per case

BASE = dict(segments=(1.0, 1.0, 1.0), eta_pi=0.3, walk=0.1, flip=0.05, weight=0.01)
# the reference run built this schedule at import, before x64 was on: float32 values
RSS = bpm.rss_step(1.0, np.asarray(np.float32([0.02, 0.006]), np.float64))
LENGTH, SPU = 4.0, 20
WALLS = {
    "ideal": dict(clearance=(0.0, 0.0)),
    "circle": dict(clearance=(0.01, 0.008)),
    "ellipse": dict(clearance=(0.012, 0.008), clearance_minor=(0.006, 0.008), clearance_angle=(0.4, -1.0)),
}


#: cases also run through the checkpointed gradient, vmap and sweep (the others: simulate and grad)
FULL = ("circle+gauge", "ellipse", "smooth+gauge", "profile")


def _profile():
    return bpm.ClearanceProfile.washout(jnp.array([0.01, 0.008]), 2.0, 3.0, 0.006, spacing=0.25, length=8.0,
                                        minor_enlargement=0.002, angle=0.3)


def cases():
    """(name, params, simulate keywords) for every wall/gauge/smoothing combination."""
    out = []
    for wname, w in WALLS.items():
        for gauge in (False, True):
            p = bpm.Params(**BASE, **w, tilt_limit=0.015 if gauge else None)
            out.append((f"{wname}{'+gauge' if gauge else ''}", p, {}))
    for gauge in (False, True):
        p = bpm.Params(**BASE, **WALLS["circle"], tilt_limit=0.015 if gauge else None)
        out.append((f"profile{'+gauge' if gauge else ''}", p, dict(clearance_profile=_profile())))
        out.append((f"smooth{'+gauge' if gauge else ''}", p, dict(contact_smoothing=0.01)))
    return out


def _traj_arrays(prefix, tr):
    names = ("hole_inclination", "bit_tilt", "bit_force", "contact_force", "stabilizer_offset", "ncp_residual",
             "gauge_force", "position", "hole_tangent", "hole_azimuth_arc")
    return {f"{prefix}/{n}": np.asarray(getattr(tr, n)) for n in names if hasattr(tr, n)}


CASE_NAMES = [c[0] for c in cases()] + ["solver"]


def compute(names=None):
    res = {}
    for name, p, kw in cases():
        if names is not None and name not in names:
            continue
        for kin in ("angles", "exact"):
            key = f"{name}/{kin}"
            tr = bpm.simulate(p, RSS, LENGTH, SPU, kinematics=kin, **kw)
            res.update(_traj_arrays(f"{key}/simulate", tr))

            def loss(eta, f, ck=None, p=p, kin=kin, kw=kw):
                q = p.replace(eta_pi=eta)
                t = bpm.simulate(q, bpm.rss_step(1.0, f), LENGTH, SPU, kinematics=kin, checkpoint=ck, **kw)
                return t.hole_inclination[-1] + 10 * jnp.sum(t.bit_tilt[-1] ** 2) + jnp.sum(t.contact_force[-5:] ** 2)

            f0 = jnp.array([0.02, 0.006])
            g = jax.grad(loss, argnums=(0, 1))(jnp.asarray(0.3), f0)
            res[f"{key}/grad"] = np.concatenate([np.ravel(g[0]), np.ravel(g[1])])
            if name not in FULL:
                continue
            g = jax.grad(loss, argnums=(0, 1))(jnp.asarray(0.3), f0, 5)
            res[f"{key}/grad_checkpoint"] = np.concatenate([np.ravel(g[0]), np.ravel(g[1])])
            etas = jnp.array([0.2, 0.3, 0.45])
            hd = jax.vmap(lambda e, p=p, kin=kin, kw=kw: bpm.simulate(p.replace(eta_pi=e), RSS, LENGTH, SPU,
                                                                     kinematics=kin, **kw).bit_tilt[-1])(etas)
            res[f"{key}/vmap"] = np.asarray(hd)
        if not kw and name in FULL:
            sw = bpm.sweep(p, RSS, LENGTH, SPU, grid={"eta_pi": [0.2, 0.3, 0.45]}, window=1.0)
            for field in ("final_direction", "final_tilt", "curvature", "amplitude", "max_contact_force",
                          "contact_fraction", "ncp_residual_max", "status"):
                if hasattr(sw, field):
                    res[f"{name}/sweep/{field}"] = np.asarray(getattr(sw, field))
            ss = bpm.steady_state(p, jnp.array([0.02, 0.006]))
            for field in ("curvature", "bit_tilt", "contact_force", "gauge_force"):
                res[f"{name}/steady/{field}"] = np.asarray(getattr(ss, field))
            res[f"{name}/contact_tangent"] = np.asarray(bpm.contact_tangent(p, jnp.array([0.02, 0.006])))
    if names is not None and "solver" not in names:
        return res
    # the solver entry points themselves
    rng = np.random.default_rng(3)
    for m in (1, 2, 3, 4):
        S = rng.normal(size=(m, m))
        C = jnp.asarray(S @ S.T / m + 0.5 * np.eye(m))
        q = jnp.asarray(rng.normal(size=(m, 2)))
        R = jnp.asarray(np.abs(rng.normal(size=m)) * 0.6)
        R = R.at[0].set(0.0) if m > 2 else R
        axes = jnp.stack([R * 1.3, R * 0.7], -1)
        ang = jnp.asarray(rng.normal(size=m))
        for label, fn in (
            ("circle", lambda q, C, R: bpm.solve_contact(q, C, R)),
            ("smooth", lambda q, C, R: bpm.solve_contact(q, C, R, smoothing=0.05)),
            ("ellipse", lambda q, C, R: bpm.solve_contact_ellipse(q, C, jnp.stack([R * 1.3, R * 0.7], -1), ang)),
        ):
            F, dF = jax.jvp(fn, (q, C, R), (jnp.ones_like(q), 0.1 * jnp.ones_like(C), jnp.ones_like(R)))
            res[f"solver/{label}/{m}/F"] = np.asarray(F)
            res[f"solver/{label}/{m}/dF"] = np.asarray(dF)
        F = bpm.solve_contact(q, C, R)
        Cb = C[:, :, None, None] * jnp.eye(2)
        res[f"solver/residual/circle/{m}"] = np.asarray(bpm.contact_residual(q, Cb, R, F))
        res[f"solver/residual/smooth/{m}"] = np.asarray(bpm.contact_residual(q, Cb, R, F, smoothing=0.05))
        Fe = bpm.solve_contact_ellipse(q, C, axes, ang)
        res[f"solver/residual/ellipse/{m}"] = np.asarray(bpm.ellipse_contact_residual(q, C, axes, ang, Fe))
    pts = jnp.asarray(rng.normal(size=(7, 2)))
    res["solver/project"] = np.asarray(bpm.project_ellipse(pts, 1.2, 0.4, 0.3))
    return res


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    if sys.argv[1] == "write":  # write CASE: one case per process
        os.makedirs(REFERENCE, exist_ok=True)
        name = sys.argv[2]
        r = compute([name])
        np.savez_compressed(os.path.join(REFERENCE, name + ".npz"), **r)
        print(f"wrote {len(r)} arrays for {name}")
    elif sys.argv[1] == "names":
        print(" ".join(CASE_NAMES))
