"""Command line (installed as ``bpm-jax``; also ``python -m bpm_jax``).

- ``bpm-jax demo [--out DIR] [--quick]``: the README's main job (seed step responses
  and a small stability map, PNG + CSV).
- ``bpm-jax run scenario.toml [--out DIR] [--units si|us]``: simulate one scenario file;
  writes the trajectory CSV, step-response and well-path figures (and a survey CSV for
  physical scenarios); ``--units`` (or the scenario's ``[output] units``) names the
  physical columns', the well path's and the survey's units (`read_survey_csv` reads
  either survey back by its header).
- ``bpm-jax sweep scenario.toml [--out DIR] [--resume] [--cluster ADDRESS]``: the
  scenario's ``[sweep]`` grid with a progress bar; writes the metrics chunk by chunk
  to the Parquet store ``sweep_store/`` (``--resume`` continues it), the per-case
  metrics CSV and, for an (ηΠ, clearance) grid, the stability map.
- ``bpm-jax stability scenario.toml [--out DIR] [--contact C]``: onset curves
  ηΠ*(walk) and ηΠ*(flip) (or the scenario's ``[stability]`` curves); writes
  ``onset_curves.csv`` and ``onset_curves.png``. A scenario with a ``[controller]``
  (which ``run`` and ``sweep`` close the loop with) is refused: the curves are the
  open loop's (`bpm_jax.closed_loop_critical_eta_pi` is the loop's onset).
- ``bpm-jax limit-cycle scenario.toml [--out DIR] [--simulations N]``: the bifurcation
  diagram of the saturated spirals of the scenario's BHA and tilt limit: the branch born
  at the onset (`bpm_jax.spiral_branch`, ηΠ from 0.3 to 0.99 ηΠ*) with its stability,
  every coexisting rotating wave (`bpm_jax.rotating_waves`) at 8 of those ηΠ, and N
  long simulations (`bpm_jax.sweep`, default 5) as dots; writes ``limit_cycle.csv``,
  ``limit_cycle_waves.csv``, ``limit_cycle_sim.csv`` and ``limit_cycle.png``.

- ``bpm-jax tendency bha.toml [--out DIR] [--units us|si] [--stabilizer N]``: the steady
  build and walk tendency of a BHA deck (`bpm_jax._deck`) against WOB, RSS force and the
  gauge of each non-ideal stabilizer (or of those named by ``--stabilizer``), with the
  side force at the bit and each stabilizer; prints the table and writes
  ``tendency.csv`` and ``tendency.png``.

The scenario format is documented in `bpm_jax._scenario`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from ._demo import _write_csv


def _parser():
    parser = argparse.ArgumentParser(prog="bpm-jax", description="Borehole propagation model (JAX)")
    sub = parser.add_subparsers(dest="command")
    d = sub.add_parser("demo", help="seed step responses and a small stability map; write PNG and CSV files")
    d.add_argument("--out", default="bpm_out", help="output folder (default: bpm_out)")
    d.add_argument("--steps-per-unit", type=int, default=100)
    d.add_argument("--quick", action="store_true", help="tiny sizes (a smoke test)")
    d.add_argument("--float32", action="store_true", help="run in float32 instead of float64")
    for name, text in (("run", "simulate a scenario file"), ("sweep", "run a scenario's [sweep] grid"),
                       ("stability", "onset curves ηΠ* against bit walk and flip (or the [stability] table)"),
                       ("limit-cycle", "the spiral branch (rotating waves) of the scenario's BHA and tilt limit")):
        r = sub.add_parser(name, help=text)
        r.add_argument("scenario", help="scenario TOML file")
        r.add_argument("--out", default=None, help="output folder (default: the scenario's [output] dir)")
        r.add_argument("--quiet", action="store_true", help="no progress bar")
        if name == "run":
            r.add_argument("--units", choices=("si", "us"), default=None,
                           help="units of the physical columns and figures: si (m, kN, °/30 m) or us (ft, klbf, "
                                "°/100 ft) (default: the scenario's [output] units, else si)")
        if name == "limit-cycle":
            r.add_argument("--simulations", type=int, default=5, metavar="N",
                           help="long simulations to overlay as dots, at N values of ηΠ below the onset "
                                "(default 5; 0: none)")
        if name == "stability":
            r.add_argument("--contact", choices=("ideal", "free", "steady"), default=None,
                           help="linearise with ideal, free or steady-contact stabilizers (default: the "
                                "scenario's [stability] contact, else ideal)")
        if name == "sweep":
            r.add_argument("--cpu-devices", type=int, default=os.cpu_count() or 1,
                           help="on a CPU, split it into this many JAX devices so the sweep's shards run on "
                                "every core (default: the core count; ignored if XLA_FLAGS already sets it)")
            r.add_argument("--resume", action="store_true",
                           help="continue the sweep store OUT/sweep_store (kept chunks are not recomputed)")
            r.add_argument("--no-store", action="store_true",
                           help="keep the metrics in memory only (no Parquet store; needs no pyarrow)")
            r.add_argument("--cluster", default=None, metavar="ADDRESS",
                           help="run the chunks on a Dask scheduler (e.g. tcp://10.0.0.5:8786; "
                                'pip install "bpm_jax[cluster]"); the store must be on a shared file system')
    t = sub.add_parser("tendency", help="build and walk tendency of a BHA deck against WOB, RSS force and gauge")
    t.add_argument("deck", help="BHA deck TOML file (components from the bit up)")
    t.add_argument("--out", default="bpm_tendency", help="output folder (default: bpm_tendency)")
    t.add_argument("--units", choices=("us", "si"), default="us", help="force and gauge units (default: us)")
    t.add_argument("--stabilizer", action="append", default=None, metavar="N_OR_NAME",
                   help="the stabilizer whose gauge the gauge sweep varies: its number from the bit (1: near-bit) "
                        "or name; repeat for several (default: every non-ideal stabilizer)")
    t.add_argument("--float32", action="store_true", help="compute in float32 instead of float64")
    return parser


def _tendency(args) -> list[Path]:
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ._deck import BhaDeckWarning, DeckError, load_deck, reduce_deck
    from ._tendency import plot_tendency, tendency_columns

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", BhaDeckWarning)
        deck = load_deck(args.deck)
        red = reduce_deck(deck)
    for w in caught:
        print(f"warning: {w.message}")
    for note in red.notes:
        print(f"note: {note}")
    try:
        cols = tendency_columns(deck, units=args.units, stabilizer=args.stabilizer)
    except DeckError as e:
        raise SystemExit(f"bpm-jax tendency: {args.deck}: {e}") from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(cols)
    fmt = lambda v: v if isinstance(v, str) else f"{v:.6g}"  # noqa: E731
    rows = [{k: fmt(cols[k][j].item()) for k in names} for j in range(len(cols["sweep"]))]
    head = (f"bpm_jax tendency: {deck.title}; steady build/walk from steady_state at "
            f"{deck.drilling.get('inclination_deg', 0.0):g}° inclination; EI {red.flexural_stiffness:.6g} N·m² "
            f"(variation {red.ei_variation:.3g}), buoyed weight {red.distributed_weight:.6g} N/m")
    written = [_write_csv(out / "tendency.csv", rows, head)]
    widths = {k: max(len(k), *(len(r[k]) for r in rows)) for k in names}
    print(deck.title)
    print("  ".join(k.rjust(widths[k]) for k in names))
    for r in rows:
        print("  ".join(r[k].rjust(widths[k]) for k in names))
    fig = plot_tendency(cols, title=deck.title)
    fig.savefig(out / "tendency.png", dpi=110)
    plt.close(fig)
    written.append(out / "tendency.png")
    bad = float(np.max(cols["residual"]))
    if bad > 1e-6:
        print(f"warning: steady-state residual up to {bad:.2e}")
    return written


def _run(sc, out: Path, units: str | None = None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from . import plot
    from ._rollout import simulate
    from ._survey import survey, well_path, write_survey_csv
    from ._tendency import _slug
    from ._units import UnitSystem, convert, to_field

    units = units or sc.output_units
    if units is not None and sc.scales is None:
        raise SystemExit("bpm-jax run: --units needs a [physical] scenario (a scaled one has no physical outputs)")
    u = UnitSystem.of(units or "si")
    tr = simulate(sc.params, sc.rss, sc.length, sc.steps_per_unit, initial_inclination=sc.initial_inclination,
                  **sc.options)
    written = []
    # the fields every kinematics' trajectory shares (Θ0, θ0 in the angle variables about plane 2)
    hole, bit = np.asarray(tr.hole_direction), np.asarray(tr.bit_direction)
    cols = dict(xi=tr.xi, hole_inclination=hole[:, 0], hole_azimuth_arc=hole[:, 1],
                bit_inclination=bit[:, 0], bit_azimuth_arc=bit[:, 1],
                bit_tilt_2=tr.bit_tilt[:, 0], bit_tilt_3=tr.bit_tilt[:, 1],
                rss_force_2=tr.rss_force[:, 0], rss_force_3=tr.rss_force[:, 1], ncp_residual=tr.ncp_residual)
    if sc.exact:  # the exact path and true angles
        cols.update(north=tr.north, east=tr.east, tvd=tr.tvd, true_inclination=tr.hole_inclination,
                    true_azimuth=tr.hole_azimuth)
    for i in range(sc.params.n_nonideal):
        cols[f"contact_force_{i + 1}_2"] = tr.contact_force[:, i, 0]
        cols[f"contact_force_{i + 1}_3"] = tr.contact_force[:, i, 1]
    if sc.scales is not None:
        f = to_field(tr, sc.scales, azimuth0_deg=sc.path_azimuth_deg, units=u)  # SI: m, °/30 m, kN
        L, F = u.length, _slug(u.force).lower()
        cols.update({f"md_{L}": f.md, f"tvd_{L}": f.tvd, f"north_{L}": f.north, f"east_{L}": f.east,
                     "inclination_deg": f.inclination, "azimuth_deg": f.azimuth, f"dls_{_slug(u.dls)}": f.dls,
                     f"rss_force_2_{F}": f.rss_force[:, 0], f"rss_force_3_{F}": f.rss_force[:, 1]})
        for i in range(sc.params.n_nonideal):
            cols[f"contact_force_{i + 1}_{F}"] = np.linalg.norm(np.asarray(f.contact_force)[:, i], axis=-1)
    cols = {k: np.asarray(v) for k, v in cols.items()}
    rows = [{k: f"{v[j]:.10e}" for k, v in cols.items()} for j in range(len(cols["xi"]))]
    written.append(_write_csv(out / "trajectory.csv", rows, f"bpm_jax run: {sc.title}; scaled units unless named"))
    fig = plot.step_response(tr, planes=(0, 1))
    fig.suptitle(sc.title)
    fig.tight_layout()
    fig.savefig(out / "step_response.png", dpi=110)
    written.append(out / "step_response.png")
    path = well_path(tr, sc.scales, azimuth0_deg=sc.path_azimuth_deg)
    if sc.scales is not None:  # metres → the run's length unit
        path = path._replace(**{k: convert(np.asarray(getattr(path, k)), "m", u.length)
                                for k in ("md", "north", "east", "tvd")})
    fig = plot.well_path(path, units=u.length if sc.scales is not None else "ℓ1")
    fig.tight_layout()
    fig.savefig(out / "well_path.png", dpi=110)
    written.append(out / "well_path.png")
    plt.close("all")
    if sc.scales is not None:
        total = float(tr.xi[-1]) * float(sc.scales.length)
        interval = min(sc.survey_interval_m, total)
        written.append(Path(write_survey_csv(out / "survey.csv", survey(tr, sc.scales, interval,
                                                                        azimuth0_deg=sc.path_azimuth_deg),
                                             units="us" if units == "us" else "si")))
    res = float(np.max(np.asarray(tr.ncp_residual)))
    print(f"{sc.title}: ξ = {sc.length:g}, final Θ0 = ({float(hole[-1, 0]):.6g}, "
          f"{float(hole[-1, 1]):.6g}) rad, contact residual max {res:.2e}")
    return written


def _sweep(sc, out: Path, quiet: bool, resume: bool = False, no_store: bool = False, cluster=None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from . import plot
    from ._sweep import sweep

    if not sc.sweep_grid:
        raise SystemExit("bpm-jax sweep: the scenario has no [sweep] grid (e.g. eta_pi = {start, stop, num})")
    opts = dict(sc.sweep_options)
    length = opts.pop("length", sc.length)
    store = None
    if not no_store:  # the metrics chunk by chunk into OUT/sweep_store (Parquet), resumable
        import shutil

        try:
            import pyarrow  # noqa: F401
        except ImportError:
            if resume or cluster:
                raise SystemExit('bpm-jax sweep: --resume and --cluster need pyarrow: pip install "bpm_jax[sweeps]"') from None
            print('note: pyarrow is not installed, so no sweep store is written (pip install "bpm_jax[sweeps]")')
        else:
            store = out / "sweep_store"
            if not resume and (store / "_manifest.json").exists():
                shutil.rmtree(store)  # a fresh run replaces the store of an earlier one
    if (resume or cluster) and store is None:
        raise SystemExit("bpm-jax sweep: --resume and --cluster need the store (drop --no-store)")
    try:
        res = sweep(sc.params, sc.rss, length, sc.steps_per_unit, grid=sc.sweep_grid, progress=not quiet,
                    initial_inclination=sc.initial_inclination, store=store, resume=resume and store is not None,
                    cluster=cluster, **opts, **sc.options)
    except ValueError as err:
        raise SystemExit(f"bpm-jax sweep: {err}") from None
    names = list(sc.sweep_grid)
    idx = np.ndindex(*res.shape)
    rows = []
    for ix in idx:
        row = {}
        for k in names:
            v = np.asarray(res.cases[k][ix])
            row[k] = f"{float(v.ravel()[0]):.6g}"
        row.update(status=str(res.status_names()[ix]), growth_rate=f"{res.growth_rate[ix]:.6e}",
                   amplitude=f"{res.amplitude[ix]:.6e}", curvature_2=f"{res.curvature[ix][0]:.6e}",
                   curvature_3=f"{res.curvature[ix][1]:.6e}", ncp_residual_max=f"{res.ncp_residual_max[ix]:.2e}",
                   blew_up=str(bool(res.blew_up[ix])))
        for i in range(sc.params.n_nonideal):
            row[f"contact_fraction_{i + 1}"] = f"{res.contact_fraction[ix][i]:.4f}"
            row[f"max_contact_force_{i + 1}"] = f"{res.max_contact_force[ix][i]:.6e}"
        if sc.params.has_tilt_limit or "tilt_limit" in names:  # limit cycles (bit-tilt saturation)
            row.update(pitch=f"{res.pitch[ix]:.6e}", curvature_amplitude=f"{res.curvature_amplitude[ix]:.6e}",
                       spiral_radius=f"{res.spiral_radius[ix]:.6e}", circularity=f"{res.circularity[ix]:.4f}",
                       saturated_fraction=f"{res.saturated_fraction[ix]:.4f}",
                       max_gauge_force=f"{res.max_gauge_force[ix]:.6e}")
        rows.append(row)
    written = [_write_csv(out / "sweep.csv", rows, f"bpm_jax sweep: {sc.title}; scaled units")]
    if store is not None:
        written.append(store)
    if sorted(names) == ["eta_pi", "tilt_limit"]:  # limit cycles: the dogleg amplitude map
        fig = plot.stability_map(res, metric="curvature_amplitude", y="tilt_limit")
        fig.axes[0].set_title(sc.title, fontsize=9)
        fig.tight_layout()
        fig.savefig(out / "limit_cycle_map.png", dpi=110)
        plt.close(fig)
        written.append(out / "limit_cycle_map.png")
    if sorted(names) == ["clearance", "eta_pi"]:
        fig = plot.stability_map(res)
        fig.axes[0].set_title(sc.title, fontsize=9)
        fig.tight_layout()
        fig.savefig(out / "stability_map.png", dpi=110)
        plt.close(fig)
        written.append(out / "stability_map.png")
    counts = {s: int(np.sum(res.status_names() == s)) for s in ("settled", "decaying", "bounded", "growing", "blew_up")}
    import jax

    summary = ", ".join(f"{k} {v}" for k, v in counts.items())
    print(f"{sc.title}: {int(np.prod(res.shape))} cases on {len(jax.devices())} device(s); " + summary)
    return written


def _stability(sc, out: Path, contact=None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from . import plot
    from ._stability import onset_curve
    opts = dict(sc.stability)
    contact = contact or opts["contact"]
    if sc.options.get("controller") is not None:
        raise SystemExit("bpm-jax stability: the scenario has a [controller]; these onset curves are the open "
                         "loop's and are not the loop's stability: remove [controller] for the open-loop curves, "
                         "or use bpm_jax.closed_loop_critical_eta_pi / closed_loop_abscissa for the closed loop's")
    if "contact_smoothing" in sc.options:
        print("note: the onsets linearise the exact (Signorini) contact law; contact_smoothing applies to run "
              "and sweep")
    force = opts["force"] if contact == "steady" else None
    try:  # the scenario's kinematics and profile, checked by the stability functions themselves
        curves = [onset_curve(sc.params, name, vals, contact=contact, rss=force, eta_pi_range=opts["eta_pi_range"],
                              n=opts["n"], kinematics=sc.options.get("kinematics", "angles"),
                              clearance_profile=sc.options.get("clearance_profile"))
                  for name, vals in opts["curves"].items()]
    except ValueError as err:
        raise SystemExit(f"bpm-jax stability: {err}") from None
    rows = []
    for c in curves:
        deg = c.parameter in ("walk", "flip")
        for v, e, w, pch, stt in zip(c.values, c.eta_pi, c.omega, c.pitch, c.status):
            row = dict(parameter=c.parameter, value=f"{v:.10g}", value_deg=f"{np.degrees(v):.6g}" if deg else "",
                       eta_pi_critical=f"{e:.10g}", omega=f"{w:.10g}", pitch=f"{pch:.10g}", status=str(stt))
            if sc.scales is not None:
                row["pitch_m"] = f"{pch * float(sc.scales.length):.6g}"
            rows.append(row)
    head = f"bpm_jax stability: {sc.title}; contact {contact}; onset ηΠ* per value (NaN: no onset in range)"
    written = [_write_csv(out / "onset_curves.csv", rows, head)]
    fig = plot.onset_curve(curves)
    fig.suptitle(f"{sc.title} ({contact} contact)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "onset_curves.png", dpi=110)
    plt.close(fig)
    written.append(out / "onset_curves.png")
    at = float(np.asarray(sc.params.eta_pi))
    for c in curves:
        ok = np.isfinite(c.eta_pi)
        lo = f"{np.nanmin(c.eta_pi):.4g}" if ok.any() else "none"
        hi = f"{np.nanmax(c.eta_pi):.4g}" if ok.any() else "none"
        print(f"{sc.title}: ηΠ*({c.parameter}) from {lo} to {hi} over {len(c.values)} values "
              f"(the scenario's ηΠ = {at:.4g})")
    return written


def _limit_cycle(sc, out: Path, simulations: int = 5) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import jax
    import jax.numpy as jnp
    import matplotlib.pyplot as plt
    import numpy as np

    from . import plot
    from ._limit_cycle import rotating_waves, spiral_branch
    from ._sweep import STATUS, sweep

    if simulations < 0:
        raise SystemExit(f"bpm-jax limit-cycle: --simulations must be ≥ 0, got {simulations}")
    if sc.exact or sc.options.get("clearance_profile") is not None:
        print("note: the rotating wave is computed in the angle variables with the scenario's fixed clearances")
    if np.any(np.asarray(getattr(sc.rss, "forces", sc.rss)) != 0):
        print("note: a rotating wave has no RSS force; the scenario's [rss] is not used here")
    if sc.options.get("controller") is not None:
        print("note: the spiral branch and the simulations here are the open loop's; the scenario's [controller] "
              "is not used (run and sweep close the loop)")
    try:
        br = spiral_branch(sc.params)
    except ValueError as err:
        raise SystemExit(f"bpm-jax limit-cycle: {err}") from None
    ell = None if sc.scales is None else float(sc.scales.length)
    onset = float(br.onset[0])

    def fields(w, k):
        root = complex(w.rightmost[k])
        row = dict(pitch=f"{float(w.pitch[k]):.10g}", sense=f"{float(w.sense[k]):g}",
                   gauge_gain=f"{float(w.gauge_gain[k]):.10g}", gauge_force=f"{float(w.gauge_force[k]):.10g}",
                   tilt_amplitude=f"{float(w.tilt_amplitude[k]):.10g}",
                   direction_amplitude=f"{float(w.direction_amplitude[k]):.10g}",
                   curvature_amplitude=f"{float(w.curvature_amplitude[k]):.10g}",
                   spiral_radius=f"{float(w.spiral_radius[k]):.10g}", stable=str(bool(w.stable[k])),
                   growth_rate=f"{root.real:.8g}", root_frequency=f"{abs(root.imag):.8g}",
                   multiplier=f"{float(w.multiplier[k]):.8g}")
        if ell is not None:
            row.update(pitch_m=f"{float(w.pitch[k]) * ell:.6g}", spiral_radius_m=f"{float(w.spiral_radius[k]) * ell:.6g}",
                       dogleg_deg_30m=f"{np.degrees(float(w.curvature_amplitude[k]) / ell) * 30:.6g}")
        return row

    names = br.status_name()
    rows = [dict(eta_pi=f"{float(br.eta_pi[k]):.10g}", status=str(names[k]), **fields(br, k))
            for k in range(len(br.eta_pi))]
    head = (f"bpm_jax limit-cycle: {sc.title}; the spiral branch born at the ideal stabilizers' onset ηΠ* = "
            f"{onset:.10g} (no gravity, no RSS force; the scenario's clearances opened from 0); stable from the "
            "co-rotating linearisation")
    written = [_write_csv(out / "limit_cycle.csv", rows, head)]

    # every coexisting wave at 8 of the branch's ηΠ values (ideal stabilizers only)
    etas = np.asarray(br.eta_pi)[np.linspace(0, len(br.eta_pi) - 1, 8).round().astype(int)]
    ws, wrows = None, []
    if sc.params.n_nonideal and np.any(np.asarray(sc.params.clearances()) != 0):
        print("note: with a clearance the branch is followed from the ideal stabilizers' wave (each stabilizer "
              "slides on its wall or floats); rotating_waves lists ideal stabilizers' waves only, so "
              "limit_cycle_waves.csv is not written")
    else:
        ws = jax.vmap(lambda e: rotating_waves(sc.params._replace_unchecked(eta_pi=e)))(jnp.asarray(etas))
        wnames = ws.status_name()
        wrows = [dict(eta_pi=f"{etas[i]:.10g}", wave=str(k), **fields(jax.tree_util.tree_map(lambda v: v[i], ws), k))
                 for i in range(len(etas)) for k in range(wnames.shape[1]) if wnames[i, k] == "spiral"]
        written.append(_write_csv(out / "limit_cycle_waves.csv", wrows,
                                  f"bpm_jax limit-cycle: {sc.title}; every rotating wave with 0.2 ≤ |ω| ≤ 40 per ℓ1"))

    simulated = None
    if simulations:
        # long runs from a small bit tilt, reduced by sweep's limit-cycle metrics
        se = onset * np.linspace(0.4, 0.95, simulations)
        spu = int(sc.steps_per_unit)
        res = sweep(sc.params, jnp.zeros(2), 150.0, spu, grid={"eta_pi": se}, window=30.0,
                    initial_bit_inclination=jnp.asarray([1e-3, 0.0]))
        status = np.asarray(STATUS)[np.asarray(res.status)]
        simulated = dict(eta_pi=se, curvature_amplitude=np.asarray(res.curvature_amplitude), pitch=np.asarray(res.pitch))
        srows = [dict(eta_pi=f"{se[k]:.10g}", status=str(status[k]), pitch=f"{simulated['pitch'][k]:.10g}",
                      curvature_amplitude=f"{simulated['curvature_amplitude'][k]:.10g}",
                      max_gauge_force=f"{float(res.max_gauge_force[k]):.10g}") for k in range(len(se))]
        written.append(_write_csv(out / "limit_cycle_sim.csv", srows,
                                  f"bpm_jax limit-cycle: {sc.title}; simulate from a 1e-3 bit tilt, 150 ℓ1 at "
                                  f"{spu} steps per ℓ1, metrics of the last 30 ℓ1"))

    at = float(np.asarray(sc.params.eta_pi))
    fig = plot.limit_cycle(br, scales=sc.scales, mark=at, waves=ws, simulated=simulated)
    fig.suptitle(sc.title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "limit_cycle.png", dpi=110)
    plt.close(fig)
    written.append(out / "limit_cycle.png")
    stable = np.asarray(br.stable, bool)
    print(f"{sc.title}: spiral branch below ηΠ* = {onset:.4g}, pitch {np.nanmin(br.pitch):.5g} to "
          f"{np.nanmax(br.pitch):.5g} ℓ1, stable at {stable.sum()} of {stable.size} ηΠ values; "
          f"{len(wrows)} rotating waves at {len(etas)} ηΠ values (the scenario's ηΠ = {at:.4g})")
    return written


def main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    flags = os.environ.get("XLA_FLAGS")
    if getattr(args, "cpu_devices", 1) > 1 and "host_platform_device_count" not in (flags or ""):
        # must happen before JAX starts its backend (the CLI is an application; the
        # library itself never sets flags); undone when the command returns, so that a
        # main() called in a running process (tests, notebooks) leaves no flag behind for
        # the processes it starts later
        os.environ["XLA_FLAGS"] = ((flags or "") + f" --xla_force_host_platform_device_count={args.cpu_devices}").strip()
        try:
            return _command(args)
        finally:
            if flags is None:
                os.environ.pop("XLA_FLAGS", None)
            else:
                os.environ["XLA_FLAGS"] = flags
    return _command(args)


def _command(args) -> int:
    import jax

    if args.command == "tendency":
        if not args.float32:
            jax.config.update("jax_enable_x64", True)
        from ._deck import DeckError

        try:
            paths = _tendency(args)
        except DeckError as e:
            print(f"bpm-jax tendency: {e}", file=sys.stderr)
            return 2
    elif args.command == "demo":
        if not args.float32:
            jax.config.update("jax_enable_x64", True)
        from ._demo import run_demo

        kw: dict[str, Any] = dict(length=4.0, map_shape=(4, 3), map_boundary_points=2) if args.quick else {}
        paths = run_demo(args.out, steps_per_unit=args.steps_per_unit, **kw)
    else:
        from ._scenario import ScenarioError, load_scenario

        try:
            sc = load_scenario(args.scenario)
        except ScenarioError as e:
            print(f"bpm-jax {args.command}: {args.scenario}: {e}", file=sys.stderr)
            return 2
        if not sc.float32:
            jax.config.update("jax_enable_x64", True)
            sc = load_scenario(args.scenario)  # rebuild the leaves in float64
        for note in sc.notes:
            print(f"note: {note}")
        out = Path(args.out or sc.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        if args.command == "run":
            paths = _run(sc, out, args.units)
        elif args.command == "sweep":
            paths = _sweep(sc, out, args.quiet, resume=args.resume, no_store=args.no_store, cluster=args.cluster)
        elif args.command == "limit-cycle":
            paths = _limit_cycle(sc, out, args.simulations)
        else:
            paths = _stability(sc, out, args.contact)
    for p in paths:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
