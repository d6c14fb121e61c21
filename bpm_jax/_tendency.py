"""Tendency report: steady build and walk rates of a BHA deck against WOB, RSS force and gauge.

For each operating point `steady_state` gives the constant curvature κ = (κ2, κ3)
[rad per ℓ1] the BHA drills under a constant RSS force: κ2 is the build rate (the
inclination's rate, plane 2, positive up) and κ3 the walk rate (the hole's rate to
the right in the plane normal to it, plane 3; the azimuth's rate is κ3/sin I). They
are reported in °/100 ft and °/30 m. The side forces are the wall's forces on the
bit (`SteadyState.bit_force`), on each non-ideal stabilizer (`contact_force`) and on
the ideal last stabilizer, the latter from the global force balance
``F_n = −F0 − F_RSS − Σ F_i − λ q`` (q the gravity load per length, λ the span).

Each sweep varies one quantity around the deck's `[drilling]` point: the weight on
bit (ηΠ = ηW/F*), the RSS force magnitude (at the deck's toolface), and the blade OD
(the clearance) of each non-ideal stabilizer in turn, or of those chosen. All cases share one compiled steady
state (the leaves change, not the structure).
"""

from __future__ import annotations

import math
import re
from typing import Any

import jax.numpy as jnp
import numpy as np

from ._deck import BhaDeck, DeckError, load_deck, reduce_deck, stabilizer_index
from ._steady import steady_state
from ._units import UnitSystem, convert, from_physical

__all__ = ["tendency", "tendency_columns", "plot_tendency"]


def _slug(unit: str) -> str:
    return re.sub(r"[^0-9A-Za-z_]", "", unit.replace("°", "deg").replace("/", "_per_").replace("·", "").replace(
        "²", "2").replace("³", "3"))


def _gauge_key(name: str, u: UnitSystem) -> str:
    """The column of a stabilizer's blade OD: ``gauge_od_<name>_<unit>``."""
    return f"gauge_od_{_slug(name.replace(' ', '_'))}_{_slug(u.diameter)}"


def tendency_columns(deck: BhaDeck | str, *, weight_on_bit: Any = None, rss_force: Any = None, gauge: Any = None,
                     stabilizer: Any = None, inclination_deg: float | None = None,
                     units: str | UnitSystem | None = "us") -> dict[str, np.ndarray]:
    """The tendency report as a dict of NumPy columns (what `tendency` puts in a DataFrame).

    **Arguments:**

    - `deck`: a `BhaDeck` or the path of a deck TOML file.
    - `weight_on_bit`, `rss_force`: the sweeps' values in `units`' force unit; `gauge`:
      stabilizer blade ODs in its diameter unit. Default: the deck's `[tendency]`
      ranges; a sweep with neither is skipped.
    - `stabilizer`: whose blade OD the gauge sweep varies (the others keep the deck's):
      a stabilizer's number from the bit (1: near-bit) or name, or a list of them, one
      gauge sweep each. Default: every non-ideal stabilizer (all but the last) in turn.
    - `inclination_deg`: hole inclination for gravity (default: the deck's, else 0).
    - `units`: ``"us"`` (default), ``"si"`` or a `UnitSystem` for the inputs above and
      the force and gauge columns; the rates are always given in both °/100 ft and °/30 m.

    Computed in JAX's default float (float64 when ``jax_enable_x64`` is on).

    **Returns:** one row per case: ``sweep`` (which quantity varies), ``stabilizer``
    (the name of the stabilizer whose gauge varies; empty for the other sweeps), the
    operating point (WOB, RSS force, and ``gauge_od_<name>_<unit>``, the blade OD of
    every non-ideal stabilizer), ``build_deg_per_100ft``, ``walk_deg_per_100ft``,
    ``build_deg_per_30m``, ``walk_deg_per_30m``, the side force magnitude at the bit and at
    each stabilizer (column names carry the unit and the stabilizer's name), and the
    steady state's residuals. Raises `DeckError` for a deck without the
    `[drilling]` entries the model needs (WOB, eta, chi or epsilon).
    """
    if not isinstance(deck, BhaDeck):
        deck = load_deck(deck)
    u = UnitSystem.of(units)
    d = deck.drilling
    t = deck.tendency
    for k in ("weight_on_bit", "eta"):
        if k not in d:
            raise DeckError(f"[drilling] {k}: missing (the tendency report needs the nominal {k})")
    if "chi" not in d and "epsilon" not in d:
        raise DeckError("[drilling]: give chi or epsilon (the bit's angular steering resistance)")
    def si(v, unit, to):
        return None if v is None else np.atleast_1d(np.asarray(convert(np.asarray(v, float), unit, to), dtype=float))

    given = {
        "weight_on_bit": t.get("weight_on_bit") if weight_on_bit is None else si(weight_on_bit, u.force, "N"),
        "rss_force": t.get("rss_force") if rss_force is None else si(rss_force, u.force, "N"),
        "gauge": t.get("gauge") if gauge is None else si(gauge, u.diameter, "m"),
    }
    sweeps: dict[str, np.ndarray] = {k: v for k, v in given.items() if v is not None}
    if not sweeps:
        raise DeckError("[tendency]: no sweep (give weight_on_bit, rss_force or gauge values)")
    inc = math.radians(d.get("inclination_deg", 0.0) if inclination_deg is None else inclination_deg)
    red0 = reduce_deck(deck)
    stab_blade = [c.extra["blade_od"] for c in deck.components if c.type == "stabilizer"]
    names = red0.stabilizer_names
    if "gauge" in sweeps and len(stab_blade) < 2:
        raise DeckError(f"[tendency] gauge: a gauge sweep needs a non-ideal stabilizer; the deck's only "
                        f"stabilizer ({names[0]!r}) is the model's ideal one, whose clearance is not modelled")
    if stabilizer is None:
        chosen = list(range(len(stab_blade) - 1))
    else:
        if "gauge" not in sweeps:
            raise DeckError("stabilizer: selects whose gauge the gauge sweep varies, but there is no gauge sweep")
        sel = stabilizer if isinstance(stabilizer, (list, tuple)) else [stabilizer]
        chosen = list(dict.fromkeys(stabilizer_index(deck, w) for w in sel))
        for ks in chosen:
            if ks == len(stab_blade) - 1:
                raise DeckError(f"stabilizer {names[ks]!r}: the last stabilizer is the model's ideal one, whose "
                                "gauge changes nothing; choose one below it")
    W0, F0 = d["weight_on_bit"], d.get("rss_force", 0.0)
    tf = math.radians(d.get("rss_toolface_deg", 0.0))
    bit = {k: d[k] for k in ("eta", "chi", "epsilon", "walk_deg", "flip_deg") if k in d}
    # (sweep, index of the stabilizer whose gauge varies or -1, value)
    cases: list[tuple[str, int, float]] = [(name, -1, float(v)) for name, vals in sweeps.items() if name != "gauge"
                                           for v in vals]
    if "gauge" in sweeps:
        cases += [("gauge", k, float(v)) for k in chosen for v in sweeps["gauge"]]

    rows: list[dict[str, Any]] = []
    for name, k_stab, val in cases:
        W, F, blades = W0, F0, list(stab_blade)
        if name == "weight_on_bit":
            W = float(val)
        elif name == "rss_force":
            F = float(val)
        else:
            blades[k_stab] = float(val)
        red = reduce_deck(deck, gauge=float(val), stabilizer=k_stab + 1) if name == "gauge" else red0
        setup = from_physical(**red.physical(), weight_on_bit=W, **bit)
        p, sc = setup.params, setup.scales
        f = np.array([math.cos(tf), math.sin(tf)]) * F / float(sc.force)
        s = steady_state(p, jnp.asarray(f, p.dtype), inc)
        kappa = np.asarray(s.curvature, float)
        fc = np.asarray(s.contact_force, float).reshape(-1, 2)
        fb = np.asarray(s.bit_force, float)
        lam = float(sum(p.segments))
        load = np.array([-float(p.weight) * math.sin(inc), 0.0])
        f_ideal = -fb - f - fc.sum(axis=0) - lam * load
        Fs = float(sc.force)
        rate = lambda k, unit: float(convert(k / float(sc.length), "rad/m", unit))  # noqa: E731
        force = lambda x: float(convert(np.hypot(*x) * Fs, "N", u.force))  # noqa: E731
        row = {"sweep": name, "stabilizer": "" if k_stab < 0 else names[k_stab],
               f"weight_on_bit_{_slug(u.force)}": convert(W, "N", u.force),
               f"rss_force_{_slug(u.force)}": convert(F, "N", u.force)}
        for i in range(len(blades) - 1):
            row[_gauge_key(names[i], u)] = convert(blades[i], "m", u.diameter)
        row |= {"build_deg_per_100ft": rate(kappa[0], "°/100ft"), "walk_deg_per_100ft": rate(kappa[1], "°/100ft"),
                "build_deg_per_30m": rate(kappa[0], "°/30m"), "walk_deg_per_30m": rate(kappa[1], "°/30m"),
                f"side_force_bit_{_slug(u.force)}": force(fb)}
        for i, sname in enumerate(red.stabilizer_names):
            fi = fc[i] if i < len(fc) else f_ideal
            row[f"side_force_{_slug(sname.replace(' ', '_'))}_{_slug(u.force)}"] = force(fi)
        row["residual"] = float(s.residual)
        row["ncp_residual"] = float(s.ncp_residual)
        rows.append(row)
    cols = list(rows[0])
    return {c: np.asarray([r[c] for r in rows]) for c in cols}


def tendency(deck: BhaDeck | str, **kwargs: Any) -> Any:
    """The tendency report of a deck as a `pandas.DataFrame` (one row per case).

    The keywords and columns are those of `tendency_columns`; the frame's
    ``attrs["units"]`` holds the `UnitSystem` and ``attrs["title"]`` the deck's title.
    Needs pandas (``pip install pandas``, or the ``field`` extra); without it use
    `tendency_columns`, which returns the same columns as NumPy arrays.
    """
    try:
        import pandas as pd
    except ModuleNotFoundError:  # pragma: no cover - depends on the environment
        raise ModuleNotFoundError("tendency() returns a pandas DataFrame: pip install pandas "
                                  "(or use tendency_columns, which needs only NumPy)") from None
    if not isinstance(deck, BhaDeck):
        deck = load_deck(deck)
    cols = tendency_columns(deck, **kwargs)
    df = pd.DataFrame(cols)
    df.attrs["units"] = UnitSystem.of(kwargs.get("units", "us"))
    df.attrs["title"] = deck.title
    return df


def plot_tendency(columns: Any, *, title: str | None = None) -> Any:
    """Figure of a tendency report (`tendency_columns` or `tendency`'s DataFrame):
    one column of panels per sweep (a gauge sweep per stabilizer), build and walk
    (°/100 ft, °/30 m on the right axis) above and the side forces below. Returns the
    `Figure`."""
    import matplotlib.pyplot as plt

    cols = {k: np.asarray(columns[k]) for k in columns}
    which = cols["stabilizer"] if "stabilizer" in cols else np.full(len(cols["sweep"]), "")
    sweeps = list(dict.fromkeys(zip(cols["sweep"].tolist(), which.tolist())))

    def xkey(s, name):
        prefix = {"weight_on_bit": "weight_on_bit_", "rss_force": "rss_force_",
                  "gauge": f"gauge_od_{_slug(name.replace(' ', '_'))}_"}[s]
        return next(k for k in cols if k.startswith(prefix) and "_" not in k[len(prefix):])

    forces = [k for k in cols if k.startswith("side_force_")]
    fig, axes = plt.subplots(2, len(sweeps), figsize=(4.2 * len(sweeps), 6.4), squeeze=False, sharey="row")
    to30 = float(convert(1.0, "°/100ft", "°/30m"))
    for j, (s, name) in enumerate(sweeps):
        m = (cols["sweep"] == s) & (which == name)
        xk = xkey(s, name)
        x = cols[xk][m]
        ax = axes[0, j]
        ax.plot(x, cols["build_deg_per_100ft"][m], "o-", label="build")
        ax.plot(x, cols["walk_deg_per_100ft"][m], "s--", label="walk")
        ax.axhline(0.0, color="0.7", lw=0.8)
        ax.grid(alpha=0.3)
        if j == 0:
            ax.set_ylabel("°/100 ft")
            ax.legend(fontsize=8)
        if j == len(sweeps) - 1:
            sec = ax.secondary_yaxis("right", functions=(lambda y: y * to30, lambda y: y / to30))
            sec.set_ylabel("°/30 m")
        ax2 = axes[1, j]
        for k in forces:
            ax2.plot(x, cols[k][m], ".-", label=k[len("side_force_"):])
        ax2.grid(alpha=0.3)
        unit = xk.split("_")[-1]
        ax2.set_xlabel(f"{s.replace('_', ' ')} [{unit}]" if s != "gauge" else f"{name} blade OD [{unit}]")
        if j == 0:
            ax2.set_ylabel(f"side force [{forces[0].rsplit('_', 1)[-1]}]" if forces else "side force")
            ax2.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
