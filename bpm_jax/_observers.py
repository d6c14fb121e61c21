"""What a rollout records: the observers of the one `lax.scan` (`bpm_jax._rollout`).

An observer is a frozen, hashable dataclass (static under `jax.jit`) with three
methods, called by the rollout around its kinematics' steps:

- `init(ctx)`: the accumulator carried through the scan (a pytree);
- `see_state(carry, state, ctx)` (optional): the carry after seeing the kinematics'
  state at the start of each step (default: unchanged);
- `update(carry, output, index, ctx)`: after the step from grid point `index`
  (an unbatched int32, the ring buffer's step index) produced `output` (that
  step's `StepOutput`/`ExactStepOutput`, describing ξ_index): the new carry and what
  the scan stores for this step (``None`` for nothing);
- `finalize(carry, saved, last, forces, ctx)`: the result, from the final carry, the
  stored per-step values, the output `last` at ξ = length and the ``N + 1`` applied
  forces.

`ctx` is a `Context`: the static grid, number of steps, dtype, the kinematics and
its (traceable) start; ``ctx.kinematics.directions(output, ctx.start)`` is the
angle view ``(Θ0, ψ)`` of an output that kinematics-independent observers read.

The concrete observers:

- `SaveAll` (the default of `simulate`): every output, assembled by the kinematics
  into its trajectory;
- `FinalState`: only the trajectory's last sample, at ξ = length (no per-step storage);
- `StabilityMetrics`: `sweep`'s on-the-fly stability and limit-cycle metrics.

A new way of recording is a new observer, not a new rollout.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["Observer", "Context", "SaveAll", "FinalState", "StabilityMetrics"]


class Context(NamedTuple):
    """What an observer may read besides the outputs (module docstring)."""

    grid: Any  # the static `Grid`
    N: int  # steps of the rollout
    dtype: Any
    kinematics: Any  # the `Kinematics`
    start: Any  # its start (from `Kinematics.prepare`)


class Observer:
    """Base of the observers (module docstring)."""

    def init(self, ctx: Context) -> Any:
        return ()

    def see_state(self, carry, state, ctx: Context) -> Any:
        """The carry after seeing the kinematics' `state` at the start of a step
        (before `update`); the default ignores it (`bpm_jax._periodic` reads it)."""
        return carry

    def update(self, carry, output, index, ctx: Context):
        raise NotImplementedError  # pragma: no cover - interface

    def finalize(self, carry, saved, last, forces, ctx: Context) -> Any:
        raise NotImplementedError  # pragma: no cover - interface


@dataclasses.dataclass(frozen=True)
class SaveAll(Observer):
    """Record every step: the kinematics' trajectory (`Trajectory`/`ExactTrajectory`)."""

    def update(self, carry, output, index, ctx):
        return carry, output

    def finalize(self, carry, saved, last, forces, ctx):
        outs = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]], axis=0), saved, last)
        return ctx.kinematics.assemble(outs, forces, ctx.grid, ctx.N, ctx.dtype, ctx.start)


@dataclasses.dataclass(frozen=True)
class FinalState(Observer):
    """Record nothing per step: the result is the kinematics' trajectory at ξ = length
    only, its fields without the sample axis (e.g. ``bit_tilt`` ``(2,)``, ``xi`` a
    scalar): what ``simulate(...)`` gives at index ``-1``, with memory O(1) in the
    length (e.g. for gradients of an end state)."""

    def update(self, carry, output, index, ctx):
        return carry, None

    def finalize(self, carry, saved, last, forces, ctx):
        one = jax.tree_util.tree_map(lambda a: a[None], last)
        traj = ctx.kinematics.assemble(one, forces[-1:], ctx.grid, 0, ctx.dtype, ctx.start)
        traj = dataclasses.replace(traj, xi=jnp.full((1,), ctx.N * ctx.grid.h, ctx.dtype))
        return jax.tree_util.tree_map(lambda a: a[0], traj)


def _norm(v):
    s = jnp.sum(v * v, axis=-1)
    return jnp.sqrt(jnp.where(s > 0, s, 1.0)) * (s > 0)


@dataclasses.dataclass(frozen=True)
class StabilityMetrics(Observer):
    """`sweep`'s per-case metrics, accumulated on the fly (`SweepResult` documents
    them). `window`: the metric window ``w`` in steps (W1 the steps ``N − 2w`` to
    ``N − w``, W2 the last ``w``); `blowup`: the bit tilt |ψ| in radians counted as
    blow-up. Reads the kinematics' angle view ``(Θ0, ψ)`` of each output and its
    contact, gauge and residual fields; returns a dict of per-case arrays."""

    window: int
    blowup: float = 1.0

    def _clipped(self, x):
        return jnp.where(jnp.isfinite(x), jnp.clip(x, -self.blowup, self.blowup), self.blowup)

    @staticmethod
    def _big(x):
        return jnp.where(jnp.isfinite(x), jnp.clip(x, -1e6, 1e6), 0.0)

    def init(self, ctx):
        m = len(ctx.grid.segments) - 1
        dtype = ctx.dtype
        z2 = jnp.zeros(2, dtype)
        zm = jnp.zeros(m, dtype)
        zero = jnp.zeros((), dtype)
        return dict(
            psi_prev=z2, d1=zero, d2=zero, dref=zero, pmax=jnp.full(2, -jnp.inf, dtype),
            pmin=jnp.full(2, jnp.inf, dtype), s0=zero, st=zero, stt=zero, sy=z2, sty=z2, contact=zm, fmax=zm,
            ncp=zero, bad=jnp.zeros((), bool), jbad=jnp.asarray(ctx.N, jnp.int32),
            # limit-cycle metrics: W1 means of κ and ψ, then crossings and extremes in W2
            Theta_prev=z2, x_prev=z2, k1=z2, psi1=z2, kmax=jnp.full(2, -jnp.inf, dtype),
            kmin=jnp.full(2, jnp.inf, dtype), ncross=z2, tfirst=z2, tlast=z2, nsame=z2, rmax=zero,
            rmin=jnp.asarray(jnp.inf, dtype), sat=zero, gmax=zero,
        )

    def update(self, acc, out, j, ctx):
        big, w, h, N, dtype = self._big, self.window, ctx.grid.h, ctx.N, ctx.dtype
        m = len(ctx.grid.segments) - 1
        zm = jnp.zeros(m, dtype)
        j1, j2 = N - 2 * w, N - w
        Theta, psi = ctx.kinematics.directions(out, ctx.start)
        bad = ~(jnp.all(jnp.isfinite(Theta)) & jnp.all(jnp.isfinite(psi))) | (jnp.max(jnp.abs(psi)) > self.blowup)
        Theta, psi = big(Theta), self._clipped(psi)
        rate = jnp.where(j > 0, _norm(psi - acc["psi_prev"]) / h, 0.0)
        in1 = (j >= j1) & (j < j2)
        in2 = j >= j2
        t = (j - j2).astype(dtype) * h
        fc = big(out.contact_force)
        fn = _norm(fc) if m else zm
        kappa = jnp.where(j > 0, (Theta - acc["Theta_prev"]) / h, 0.0)
        x = kappa - acc["k1"] / w  # deviation from the W1 mean curvature (W1 complete in W2)
        cross = in2 & (j > j2) & (x * acc["x_prev"] < 0)
        tc = t - h * x / jnp.where(cross, x - acc["x_prev"], 1.0)
        same = cross & (acc["ncross"] >= 2) & (jnp.mod(acc["ncross"], 2) == 0)
        r = _norm(psi - acc["psi1"] / w)
        gn = _norm(big(out.gauge_force))
        a = dict(
            psi_prev=psi,
            d1=jnp.where(in1, jnp.maximum(acc["d1"], rate), acc["d1"]),
            d2=jnp.where(in2, jnp.maximum(acc["d2"], rate), acc["d2"]),
            dref=jnp.maximum(acc["dref"], rate),
            pmax=jnp.where(in2, jnp.maximum(acc["pmax"], psi), acc["pmax"]),
            pmin=jnp.where(in2, jnp.minimum(acc["pmin"], psi), acc["pmin"]),
            s0=acc["s0"] + in2,
            st=acc["st"] + in2 * t,
            stt=acc["stt"] + in2 * t * t,
            sy=acc["sy"] + in2 * Theta,
            sty=acc["sty"] + in2 * t * Theta,
            contact=acc["contact"] + (fn > 0),
            fmax=jnp.maximum(acc["fmax"], fn),
            ncp=jnp.maximum(acc["ncp"], big(out.ncp_residual)),
            bad=acc["bad"] | bad,
            jbad=jnp.where(bad & ~acc["bad"], j, acc["jbad"]),
            Theta_prev=Theta,
            x_prev=x,
            k1=acc["k1"] + in1 * kappa,
            psi1=acc["psi1"] + in1 * psi,
            kmax=jnp.where(in2, jnp.maximum(acc["kmax"], kappa), acc["kmax"]),
            kmin=jnp.where(in2, jnp.minimum(acc["kmin"], kappa), acc["kmin"]),
            ncross=acc["ncross"] + cross,
            tfirst=jnp.where(cross & (acc["ncross"] == 0), tc, acc["tfirst"]),
            # the last crossing of the first one's type (an even count after it): whole
            # periods between them, so a window mean off the cycle's centre, which moves
            # up- and down-crossings opposite ways, cancels
            tlast=jnp.where(same, tc, acc["tlast"]),
            nsame=jnp.where(same, acc["ncross"], acc["nsame"]),
            rmax=jnp.where(in2, jnp.maximum(acc["rmax"], r), acc["rmax"]),
            rmin=jnp.where(in2, jnp.minimum(acc["rmin"], r), acc["rmin"]),
            sat=acc["sat"] + in2 * (gn > 0),
            gmax=jnp.maximum(acc["gmax"], gn),
        )
        return a, None

    def finalize(self, acc, saved, last, forces, ctx):
        big, w, h, N, dtype = self._big, self.window, ctx.grid.h, ctx.N, ctx.dtype
        Theta_last, psi_last = ctx.kinematics.directions(last, ctx.start)
        Theta_end = big(Theta_last)
        psi_end = self._clipped(psi_last)
        bad = acc["bad"] | ~jnp.all(jnp.isfinite(Theta_last)) | ~jnp.all(jnp.isfinite(psi_last))
        den = acc["s0"] * acc["stt"] - acc["st"] ** 2
        curvature = (acc["s0"] * acc["sty"] - acc["st"] * acc["sy"]) / jnp.where(den > 0, den, 1.0)
        tiny = jnp.finfo(dtype).tiny
        growth = (jnp.log(acc["d2"] + tiny) - jnp.log(acc["d1"] + tiny)) / (w * h)
        swing = acc["kmax"] - acc["kmin"]
        c = jnp.argmax(swing)  # the plane where κ swings most
        ns = acc["nsame"][c]  # half-periods between the first and the last same-type crossing
        pitch = jnp.where(ns >= 2, 2.0 * (acc["tlast"][c] - acc["tfirst"][c]) / jnp.where(ns >= 2, ns, 1.0), jnp.nan)
        kamp = jnp.max(swing) / 2
        rmax = acc["rmax"]
        return dict(
            pitch=jnp.where(bad, jnp.nan, pitch),
            curvature_amplitude=jnp.where(bad, 0.0, kamp),
            spiral_radius=jnp.where(bad, 0.0, kamp * (pitch / (2 * jnp.pi)) ** 2),
            circularity=jnp.where(bad | (rmax <= 0), 0.0, acc["rmin"] / jnp.where(rmax > 0, rmax, 1.0)),
            saturated_fraction=jnp.where(bad, 0.0, acc["sat"] / w),
            max_gauge_force=jnp.where(bad, 0.0, acc["gmax"]),
            curvature=jnp.where(bad, 0.0, curvature),
            final_direction=Theta_end,
            final_tilt=psi_end,
            growth_rate=growth,
            settled=acc["d2"] <= 1e-6 * acc["dref"],
            amplitude=jnp.where(bad, self.blowup, jnp.max(acc["pmax"] - acc["pmin"]) / 2),
            contact_fraction=acc["contact"] / N,
            max_contact_force=acc["fmax"],
            ncp_residual_max=acc["ncp"],
            blew_up=bad,
            blowup_at=acc["jbad"].astype(dtype) * h,
        )
