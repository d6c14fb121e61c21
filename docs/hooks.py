"""MkDocs hook: publish repository files that the pages link to, from where they live.

The example scenarios, the notebooks and the benchmarks' work-precision figure stay
where the package, the tests and the benchmark runner keep them; this hook adds them to
the site under the same relative paths (``bpm_jax/scenarios/*.toml``,
``notebooks/*.ipynb``, ``benchmarks/work_precision.png``), so the pages link to them
with ordinary relative links that ``mkdocs build --strict`` checks.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
PUBLISHED = ("bpm_jax/scenarios/*.toml", "notebooks/*.ipynb", "benchmarks/work_precision.png")


def on_files(files, config):
    for pattern in PUBLISHED:
        for path in sorted(ROOT.glob(pattern)):
            rel = path.relative_to(ROOT).as_posix()
            files.append(File(rel, str(ROOT), config["site_dir"], config["use_directory_urls"]))
    return files
