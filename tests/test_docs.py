"""The documentation cannot rot: its snippets run, its API reference names every public
name, its generated page is up to date, and the README links only to what exists.

Each page's ``python`` code blocks run in order in one namespace (a page reads like a
session); a block preceded by a ``<!-- not run: reason -->`` comment is shown, not run.
The snippets use short runs (ξ = 10 at 20 steps per ℓ1 and a shared BHA), so most pages
share one compiled rollout.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import re
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(p.relative_to(ROOT).as_posix() for p in DOCS.rglob("*.md")) + ["README.md"]
_FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```\s*$", re.S | re.M)
_NOT_RUN = re.compile(r"<!--\s*not run:[^>]*-->\s*$")


def python_blocks(text: str) -> list[tuple[str, bool]]:
    """The page's ``python`` blocks, each with whether it runs (no not-run comment
    on the line before its fence)."""
    blocks = []
    for m in _FENCE.finditer(text):
        if m.group(1) != "python":
            continue
        before = text[:m.start()].rstrip("\n").rsplit("\n", 1)[-1]
        blocks.append((m.group(2), not _NOT_RUN.search(before)))
    return blocks


def test_python_blocks_found():
    # the extraction itself: a run block, a not-run block, and other languages ignored
    text = "a\n```python\nx = 1\n```\n<!-- not run: slow -->\n```python\ny = 2\n```\n```bash\nls\n```\n"
    assert python_blocks(text) == [("x = 1\n", True), ("y = 2\n", False)]


@pytest.mark.parametrize("page", [p for p in PAGES if any(r for _, r in python_blocks((ROOT / p).read_text()))])
def test_page_snippets_run(page, tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.chdir(tmp_path)  # snippets that write files write them here
    namespace: dict = {"__name__": f"docs:{page}"}
    for i, (code, runs) in enumerate(python_blocks((ROOT / page).read_text())):
        compiled = compile(code, f"{page} (python block {i + 1})", "exec")  # every block at least parses
        if runs:
            exec(compiled, namespace)
    plt.close("all")


def _bpm_calls(code: str):
    """``(dotted name, keyword names)`` of every ``bpm.…`` attribute and call in a block."""
    import ast

    def dotted(node):
        parts = []
        while isinstance(node, ast.Attribute):
            parts.append(node.attr)
            node = node.value
        return ".".join(reversed(parts)) if isinstance(node, ast.Name) and node.id == "bpm" and parts else None

    found = {}
    for node in ast.walk(ast.parse(code)):
        if isinstance(node, ast.Call) and (name := dotted(node.func)):
            found.setdefault(name, set()).update(k.arg for k in node.keywords if k.arg)
        elif isinstance(node, ast.Attribute) and (name := dotted(node)):
            found.setdefault(name, set())
    return found


@pytest.mark.parametrize("page", [p for p in PAGES if python_blocks((ROOT / p).read_text())])
def test_page_snippets_name_what_exists(page):
    # every block, run or not: each bpm.NAME resolves, and each keyword of a call is one
    # the callee takes (so a not-run block still fails when an API it shows is renamed)
    import inspect

    import bpm_jax

    for code, _ in python_blocks((ROOT / page).read_text()):
        for name, keywords in _bpm_calls(code).items():
            obj = bpm_jax
            for part in name.split("."):
                if isinstance(obj, type) or isinstance(obj, types.ModuleType) or part in dir(obj):
                    assert hasattr(obj, part), f"{page}: bpm.{name}"
                    obj = getattr(obj, part)
                else:  # an attribute of a value (a result's field): not checked statically
                    break
            else:
                if keywords and callable(obj):
                    params = inspect.signature(obj).parameters
                    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
                        assert keywords <= set(params), f"{page}: bpm.{name}({', '.join(sorted(keywords - set(params)))}=)"


def test_not_run_blocks_are_few():
    # the exception stays an exception: most examples on the pages are executed (the
    # blocks not run are those that would compile a large program of their own; the
    # static check above still resolves their names and keywords)
    counts = [(run, total) for p in PAGES for blocks in [python_blocks((ROOT / p).read_text())]
              for run, total in [(sum(r for _, r in blocks), len(blocks))]]
    run, total = map(sum, zip(*counts))
    assert total - run <= 8 and run >= total - run, (run, total)


def _documented(module: str) -> set[str]:
    """The names the API pages render with ``::: module.NAME``."""
    names = set()
    for page in (DOCS / "api").glob("*.md"):
        names |= set(re.findall(rf"^::: {re.escape(module)}\.(\w+)\s*$", page.read_text(), re.M))
    return names


def test_api_reference_covers_every_public_name():
    import bpm_jax

    public = {n for n in dir(bpm_jax) if not n.startswith("_")}
    modules = {n for n in public if isinstance(getattr(bpm_jax, n), types.ModuleType)}
    assert modules == {"contact", "internal", "kinematics", "plot"}
    top = _documented("bpm_jax")
    assert public - modules - top == set(), "bpm_jax names missing from docs/api/index.md"
    assert top - public == set(), "docs/api names that bpm_jax does not have"
    for name in modules:
        mod = getattr(bpm_jax, name)
        assert set(mod.__all__) == _documented(f"bpm_jax.{name}"), f"docs/api/{name}.md against bpm_jax.{name}.__all__"
        assert re.search(rf"^::: bpm_jax\.{name}\s*$", (DOCS / "api" / f"{name}.md").read_text(), re.M)


def test_scenario_key_page_is_the_generated_one():
    spec = importlib.util.spec_from_file_location("gen_scenario_keys", DOCS / "gen_scenario_keys.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    page = (DOCS / "scenario-keys.md").read_text()
    assert page == gen.generate(), "run: python docs/gen_scenario_keys.py"
    from bpm_jax import _scenario as S

    for key in S._RUN + S._RSS + S._PROFILE + S._STABILITY + S._PHYSICAL + S._PARAMS:
        assert f"| `{key}` |" in page, key


def test_scenario_key_generator_refuses_an_undescribed_key(monkeypatch):
    spec = importlib.util.spec_from_file_location("gen_scenario_keys_2", DOCS / "gen_scenario_keys.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    monkeypatch.setattr(gen, "TABLES", gen.TABLES + [("run", "[run]", ("a_new_key",))])
    with pytest.raises(ValueError, match="a_new_key"):
        gen.generate()


def test_version_has_one_source():
    import bpm_jax

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["hatch"]["version"]["path"] == "bpm_jax/__init__.py"
    assert re.fullmatch(r"\d+\.\d+\.\d+(\w+\d*)?", bpm_jax.__version__)
    assert importlib.metadata.version("bpm_jax") == bpm_jax.__version__, "reinstall: the metadata is stale"


def test_readme_is_a_front_page():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", readme)
    local = [link for link in links if "://" not in link]
    assert len(local) >= 20
    for link in local:
        assert (ROOT / link).exists(), link
    # every docs page is one click from the README (directly or through the docs index)
    index = (DOCS / "index.md").read_text()
    for page in DOCS.glob("*.md"):
        rel = page.relative_to(ROOT).as_posix()
        assert rel in local or page.name in index or page.name == "index.md", rel


def test_docs_quote_the_generated_benchmark_tables():
    # the tables are included from the files the benchmark runner writes, not retyped
    for name in ("results", "results_extensions"):
        assert f'--8<-- "benchmarks/{name}.md"' in (DOCS / "benchmarks" / f"{name}.md").read_text()
    runner_rows = [line for name in ("results", "results_extensions")
                   for line in (ROOT / "benchmarks" / f"{name}.md").read_text().splitlines() if line.startswith("| ")]
    for page in DOCS.rglob("*.md"):
        text = page.read_text()
        assert not any(row in text for row in runner_rows if row.count("|") > 4 and "---" not in row), page
    assert os.path.exists(ROOT / "benchmarks" / "work_precision.png")
