import csv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## Quick start", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    commands = [line.strip() for line in block.strip().splitlines() if line.strip()]
    assert len(commands) == 2
    ci = (ROOT / ".ci" / "run").read_text()
    assert commands[1] in ci
    assert "demo" in commands[0]


def test_cli_demo_writes_figures_and_csv(tmp_path, capsys):
    # the README's main job through its command line, at the --quick sizes (one demo
    # run for the suite: the figures, the CSVs and the command's report)
    from bpm_jax.__main__ import main

    assert main([]) == 2
    assert main(["demo", "--out", str(tmp_path), "--steps-per-unit", "20", "--quick"]) == 0
    assert "step_response.png" in capsys.readouterr().out
    paths = sorted(tmp_path.iterdir())
    assert [p.name for p in paths] == ["clearance_effect.csv", "clearance_effect.png", "stability_map.csv",
                                       "stability_map.png", "step_response.csv", "step_response.png"]
    for p in paths:
        assert p.stat().st_size > 500
    with open(tmp_path / "step_response.csv") as fh:
        next(fh)
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 * 81  # three ηΠ values, ξ = 0..4 at h = 1/20
    assert {"eta_pi", "xi", "hole_inclination", "contact_force_2"} <= set(rows[0])
    with open(tmp_path / "stability_map.csv") as fh:
        comment = next(fh)
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * 3 and "ideal eta_pi*" in comment and {"growth_rate", "status"} <= set(rows[0])


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb")))
def test_notebooks_run_top_to_bottom(name, monkeypatch):
    # one test per notebook, so pytest-xdist spreads them over the workers
    import warnings

    import nbformat
    from nbclient import NotebookClient
    from nbformat.warnings import MissingIDFieldWarning

    # the kernel inherits this environment: each notebook runs its reduced sizes, and its
    # closing "Checks" cell asserts the notebook's claims (an assert that fails is an error output)
    monkeypatch.setenv("BPM_JAX_NOTEBOOK_QUICK", "1")
    path = ROOT / "notebooks" / name
    with warnings.catch_warnings():
        warnings.simplefilter("error", MissingIDFieldWarning)  # stored normalised (every cell has an id)
        nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors, path.name
    last = nb.cells[-1]
    assert last.cell_type == "code" and "assert" in last.source, f"{path.name} should end with its checks"
    printed = "".join(o.get("text", "") for o in last.get("outputs", []) if o.output_type == "stream")
    assert "all checks passed" in printed, path.name
