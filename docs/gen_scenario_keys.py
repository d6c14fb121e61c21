"""Generate ``docs/scenario-keys.md``: every key a scenario file accepts.

The key lists are the validator's own (the tuples `bpm_jax._scenario` checks each
table against), so a key added to or removed from the validator changes this page.
``[params]`` and ``[physical]`` take their descriptions from the docstrings of
`bpm_jax.Params` and `bpm_jax.from_physical` (their keyword arguments); the other
tables' descriptions are written below, and generation fails if a validator key has
none or a description names a key the validator does not accept.

Run ``python docs/gen_scenario_keys.py`` after changing the scenario format;
``tests/test_docs.py`` checks that the committed page is what this script writes.
"""

from __future__ import annotations

import inspect
import re
import sys
from pathlib import Path

from bpm_jax import _scenario as S
from bpm_jax._params import Params
from bpm_jax._units import from_physical

PAGE = Path(__file__).resolve().parent / "scenario-keys.md"

#: Descriptions of the keys whose meaning no docstring states (table → key → text).
WRITTEN = {
    "top": {
        "title": "a title for the run (default: the file name without `.toml`).",
        "params": "the BHA and bit in scaled units (the `Params` fields); give this or `[physical]`.",
        "physical": "the BHA and bit in SI units (the keyword arguments of `from_physical`); give this or `[params]`.",
        "rss": "the RSS force schedule (required).",
        "run": "the run: length, grid and `simulate`'s options (required).",
        "output": "where the command writes.",
        "sweep": "the grid of `bpm-jax sweep`.",
        "stability": "the onset curves of `bpm-jax stability`.",
        "profile": "a clearance profile along depth (replaces the `[params]` clearances).",
        "controller": "closed-loop steering for `run` and `sweep`: a `PIDHold` (refused by `stability`).",
    },
    "physical": {
        "epsilon": "ε = χ/η > 0, given instead of `chi`.",
        "deck": "a BHA deck file (path relative to the scenario): the geometry, EI, weight, clearances and gauge "
                "come from it (do not give those keys), the bit law, WOB and RSS limit from its `[drilling]` "
                "unless given here.",
        "hole_diameter": "with `deck` only: the hole diameter [m] instead of the deck's `[hole]` (the clearances "
                         "follow).",
    },
    "rss": {
        "force": "a constant force `[f2, f3]` (scaled by F\\*), or the force after `step_at`.",
        "step_at": "depth ξ of a step from zero to `force` (scaled; or `step_at_m`).",
        "breaks": "depths of the force changes (scaled), with `forces`.",
        "forces": "one `[f2, f3]` per interval, one more than `breaks`.",
        "force_kn": "`force` in kN (physical scenarios), checked against `rss_limit_kn`.",
        "forces_kn": "`forces` in kN (physical scenarios), checked against `rss_limit_kn`.",
        "breaks_m": "`breaks` in metres (physical scenarios).",
        "step_at_m": "`step_at` in metres (physical scenarios).",
    },
    "run": {
        "length": "scaled hole length to drill (or `length_m`); rounded to a whole number of steps, with a note.",
        "length_m": "the length in metres (physical scenarios).",
        "steps_per_unit": "grid density (default 50); every stabilizer must fall on the grid (or set `snap`).",
        "initial_inclination": "inclination of the straight hole before ξ = 0 [rad] (or `initial_inclination_deg`).",
        "initial_inclination_deg": "the same in degrees (default 0: vertical).",
        "azimuth_deg": "reference azimuth of plane 2 [°] for surveys; the exact kinematics' `initial_azimuth`.",
        "snap": "`true` rounds the BHA lengths (and `[controller]`'s sensor offset and survey interval) to the "
                "grid when they miss it, with a note (default `false`).",
        "float32": "`true` runs in float32 (default `false`: float64).",
        "kinematics": "`\"angles\"` (default) or `\"exact\"`, as in `simulate`.",
        "rss_frame": "`\"transported\"` (default) or `\"high_side\"`; exact kinematics only.",
        "contact_smoothing": "soft walls: the force scale μ > 0 in units of F\\* (or `contact_smoothing_kn`).",
        "contact_smoothing_kn": "μ in kN (physical scenarios).",
        "ncp_sweeps": "contact solver sweeps (positive integer; `simulate`'s default 2).",
        "ncp_polish": "contact solver Newton steps (positive integer; `simulate`'s default 10).",
        "initial_bit_inclination": "bit inclination at ξ = 0 [rad] (default: along the hole).",
        "initial_bit_inclination_deg": "the same in degrees.",
    },
    "profile": {
        "kind": "`\"washout\"` (default) or `\"samples\"`.",
        "start": "washout: start of the enlarged zone [start, end) (scaled; or `start_m`).",
        "start_m": "washout: `start` in metres.",
        "end": "washout: end of the zone (scaled; or `end_m`).",
        "end_m": "washout: `end` in metres.",
        "enlargement": "washout: added to the major semi-axis (scaled, ≥ 0; or `enlargement_m`).",
        "enlargement_m": "washout: `enlargement` in metres.",
        "minor_enlargement": "washout: added to the minor semi-axis (default: `enlargement`; 0 makes a key seat).",
        "minor_enlargement_m": "washout: `minor_enlargement` in metres.",
        "spacing": "washout: spacing of the profile's grid (scaled, > 0; or `spacing_m`).",
        "spacing_m": "washout: `spacing` in metres.",
        "length": "washout: extent of the profile (default: the run's length).",
        "length_m": "washout: `length` in metres.",
        "angle_deg": "direction of the major axis from the high side [°], one or one per stabilizer (per depth for samples).",
        "depths": "samples: the depths of the rows (scaled; or `depths_m`).",
        "depths_m": "samples: `depths` in metres.",
        "major": "samples: one row per depth, one major semi-axis per non-ideal stabilizer (or `major_m`).",
        "major_m": "samples: `major` in metres.",
        "minor": "samples: the minor semi-axes, like `major` (default: circles; or `minor_m`).",
        "minor_m": "samples: `minor` in metres.",
        "interpolation": "`\"linear\"` or `\"step\"` between samples (default: step for washout, linear for samples).",
    },
    "output": {
        "dir": "output folder (default `bpm_run`; the command's `--out` overrides it).",
        "survey_interval_m": "station spacing of the survey that physical scenarios write (default 30 m).",
        "units": "`\"si\"` (default: m, kN, °/30 m) or `\"us\"` (ft, klbf, °/100 ft): the physical columns of "
                 "`run`'s trajectory and its well-path figure (physical scenarios; `--units` overrides it; the "
                 "survey CSV stays SI).",
    },
    "sweep": {
        "window": "length of the metric windows (scaled; default: `sweep`'s).",
        "chunk_size": "cases per compiled chunk (positive integer).",
        "length": "the sweep's hole length (default `[run]`'s), rounded to the grid.",
    },
    "stability": {
        "contact": "`\"ideal\"` (default), `\"free\"` or `\"steady\"`; the command's `--contact` overrides it.",
        "force": "the steady contact's force `[f2, f3]` (default: the last force of `[rss]`).",
        "force_kn": "`force` in kN (physical scenarios).",
        "eta_pi_range": "`[low, high]` of each onset's ηΠ scan (default `[0.02, 2.0]`).",
        "n": "points of that scan (integer ≥ 2, default 40).",
        "walk_deg": "an onset curve against bit walk, values in degrees.",
        "flip_deg": "an onset curve against bit flip, values in degrees.",
    },
    "controller": {
        "kind": "`\"pid_hold\"` (required; the only kind: `RecedingHorizon` is available from Python only).",
        "target": "the held direction `[Θ2, Θ3]` [rad]: plane 2 inclination and plane 3 azimuthal arc about "
                  "`[run] azimuth_deg` (or the two keys below).",
        "target_inclination_deg": "the held true inclination [°], 0 to 180 (default: the start inclination).",
        "target_azimuth_deg": "the held true azimuth [°] (default: `[run] azimuth_deg`, an arc of 0); converted "
                              "with `target_inclination_deg` to the direction whose survey reads them.",
        "kp": "proportional gain, scaled: F\\* per radian, ≥ 0, a number or a per-plane pair (default 0).",
        "ki": "integral gain: F\\* per (rad·ℓ1), ≥ 0 (default 0).",
        "kd": "derivative gain: F\\* per (rad/ℓ1), ≥ 0 (default 0).",
        "kp_kn_per_deg": "`kp` in kN per degree (physical scenarios; plain numbers only).",
        "ki_kn_per_deg_m": "`ki` in kN per (°·m) of integrated error (physical scenarios; plain numbers only).",
        "kd_kn_m_per_deg": "`kd` in kN per (°/m) of error rate (physical scenarios; plain numbers only).",
        "sensor_offset": "required: the sensor's distance behind the bit (scaled), a whole number ≥ 1 of steps "
                         "(or `sensor_offset_m`).",
        "sensor_offset_m": "`sensor_offset` in metres (physical scenarios).",
        "survey_interval": "length between survey stations, a whole number of steps, the command held between "
                           "them (scaled; default: every step).",
        "survey_interval_m": "`survey_interval` in metres (physical scenarios).",
        "noise": "standard deviation of the measurement noise [rad], a number or per-plane pair (needs `seed`).",
        "noise_deg": "`noise` in degrees.",
        "seed": "an integer ≥ 0: the noise's PRNG key `jax.random.key(seed)` (required with noise > 0).",
        "max_force": "the actuator's force limit |F| (scaled, > 0; default: `rss_limit_kn` if given, else none).",
        "max_force_kn": "`max_force` in kN (physical scenarios; at most `rss_limit_kn`).",
        "max_rate": "the actuator's largest force change per unit length, F\\* per ℓ1 (> 0; default: none).",
        "max_rate_kn_per_m": "`max_rate` in kN per metre (physical scenarios; plain numbers only).",
    },
}

#: The validator's tables, in the order a scenario usually has them.
TABLES = [
    ("params", "[params]", S._PARAMS),
    ("physical", "[physical]", S._PHYSICAL),
    ("rss", "[rss]", S._RSS),
    ("run", "[run]", S._RUN),
    ("profile", "[profile]", S._PROFILE),
    ("output", "[output]", S._OUTPUT),
    ("sweep", "[sweep]", S._SWEEP_OPTS),
    ("stability", "[stability]", S._STABILITY),
    ("controller", "[controller]", S._CONTROLLER),
]


def docstring_arguments(obj) -> dict[str, str]:
    """The ``- `name`: text`` bullets of a docstring's arguments, name → text."""
    doc = inspect.getdoc(obj) or ""
    out: dict[str, str] = {}
    for bullet in re.split(r"\n(?=- `)", doc):
        m = re.match(r"- ((?:`\w+`(?:, )?)+):\s*(.*)", bullet, re.S)
        if not m:
            continue
        text = " ".join(m.group(2).split("\n\n")[0].split())
        for name in re.findall(r"`(\w+)`", m.group(1)):
            out[name] = text
    return out


def _cell(text: str) -> str:
    """Table-cell markdown: pipes escaped, and asterisks outside code spans (F*, ψ*)."""
    parts = re.split(r"(`+[^`]*`+)", text.replace("|", "\\|"))
    return "".join(p if p.startswith("`") else re.sub(r"(?<!\\)\*", r"\\*", p) for p in parts)


def generate() -> str:
    docs = {"params": docstring_arguments(Params), "physical": docstring_arguments(from_physical)}
    lines = [
        "# Scenario keys",
        "",
        "<!-- generated by docs/gen_scenario_keys.py from the validator in bpm_jax/_scenario.py; do not edit -->",
        "",
        "Every key that `bpm-jax run`, `sweep` and `stability` accept, table by table, as the",
        "loader checks them: any other key, a wrong type or a bad value is refused with a",
        "message naming the key, and the command exits with status 2. The tables and their",
        "outputs are described on the [CLI page](cli.md); the",
        "[examples](examples.md#scenario-files) are complete files.",
        "",
        "## Top level",
        "",
        "| key | meaning |",
        "| --- | --- |",
    ]
    problems = []
    for key in S._TOP:
        text = WRITTEN["top"].get(key)
        if text is None:
            problems.append(f"top-level key {key!r} has no description")
        lines.append(f"| `{key}` | {_cell(text or '')} |")
    for name, title, keys in TABLES:
        lines += ["", f"## `{title}`", ""]
        if name == "params":
            lines += ["The scaled model parameters, the fields of `Params` (`segments` is required):", ""]
        elif name == "physical":
            lines += ["The BHA and bit in SI units, the keyword arguments of `from_physical`, or a BHA `deck`.",
                      "Any physical value here or in another table may be a string with its unit instead",
                      "(`weight_on_bit = \"25 klbf\"`, `length_m = \"1000 ft\"`, a list of such strings): plain",
                      "numbers are in the unit the key names (`_m`, `_kn`, `_deg`) or, here, in SI:", ""]
        elif name == "sweep":
            lines += ["Besides the options below, one entry per swept `Params` leaf (any key of `[params]` but",
                      "`segments`): a list of values or a range `{start, stop, num, log}`; the cases are",
                      "their Cartesian product.", ""]
        elif name == "stability":
            lines += ["Each curve key (`walk_deg`, `flip_deg`, or a scaled leaf among",
                      ", ".join(f"`{k}`" for k in S._STABILITY_CURVES if not k.endswith("_deg")) + ")",
                      "is a list or a `{start, stop, num, log}` range and gives one onset curve ηΠ\\*(value);",
                      "without any, walk and flip over ±30°.", ""]
        elif name == "controller":
            lines += ["Closes the loop of `run` and `sweep` with a `PIDHold` ([steering](steering.md)), passed to",
                      "`simulate`/`sweep` as `controller`; `[rss]` stays the feed-forward (`force = [0, 0]` for",
                      "plain feedback). The controller measures the hole direction in the angle variables about",
                      "`[run] azimuth_deg` ([CLI](cli.md#closed-loop-steering-controller)). Gains are ≥ 0",
                      "(positive gains are negative feedback).", ""]
        lines += ["| key | meaning |", "| --- | --- |"]
        for key in keys:
            text = WRITTEN.get(name, {}).get(key) or docs.get(name, {}).get(key)
            if text is None and name == "stability" and key in S._STABILITY_CURVES:
                text = f"an onset curve against the scaled leaf `{key}` (values as in `[params]`)."
            if text is None:
                problems.append(f"[{name}] {key!r} has no description")
            lines.append(f"| `{key}` | {_cell(text or '')} |")
        for key in WRITTEN.get(name, {}):
            if key not in keys:
                problems.append(f"[{name}] {key!r} is described but the validator does not accept it")
    for key in WRITTEN["top"]:
        if key not in S._TOP:
            problems.append(f"top-level key {key!r} is described but the validator does not accept it")
    if problems:
        raise ValueError("scenario key descriptions out of step with bpm_jax._scenario:\n" + "\n".join(problems))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    PAGE.write_text(generate())
    print(f"wrote {PAGE}", file=sys.stderr)
