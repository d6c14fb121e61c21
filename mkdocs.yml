site_name: bpm_jax
site_description: A JAX-accelerated, differentiable simulator of borehole propagation in directional drilling
docs_dir: docs
site_dir: build/site   # build/ is git-ignored
strict: true

theme:
  name: material
  font: false          # no web-font download: the site works offline
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The model: model.md
  - Numerics: numerics.md
  - Stability: stability.md
  - Sweeps: sweeps.md
  - Gradients, planning and calibration: gradients.md
  - Units and surveys: units.md
  - Field units, BHA decks and survey formats: field.md
  - CLI and scenario files:
      - Commands and outputs: cli.md
      - Scenario keys: scenario-keys.md
  - Closed-loop steering: steering.md
  - Beyond model D: beyond-model-d.md
  - Validation: validation.md
  - Benchmarks:
      - benchmarks/index.md
      - Full run (results.md): benchmarks/results.md
      - Options beyond model D (results_extensions.md): benchmarks/results_extensions.md
      - First-call latency (results_latency.md): benchmarks/results_latency.md
  - Gallery: gallery.md
  - Examples (notebooks, scenarios): examples.md
  - API reference:
      - api/index.md
      - bpm_jax.contact: api/contact.md
      - bpm_jax.kinematics: api/kinematics.md
      - bpm_jax.plot: api/plot.md
      - bpm_jax.internal: api/internal.md
  - Development: development.md
  - Changelog: changelog.md

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            heading_level: 3
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: true

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.betterem:        # no emphasis from the subscripts' underscores (s̃_i, λ_(k))
      smart_enable: all
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

# the generator script and the hook live beside the pages; they are not pages
exclude_docs: |
  *.py
