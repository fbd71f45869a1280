# The documentation site: `pip install -e ".[docs]" && mkdocs build --strict` (.ci/run builds it; a broken
# link or a reference to a missing name fails the build). `mkdocs serve` shows it at http://127.0.0.1:8000.
site_name: birl_jax
site_description: Batched Bayesian inverse RL from a teacher whose feedback protocol and words are unknown.
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py  # the home page is the README; the changelog a page
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # The docstrings give arrays' shapes (``[P, S]``) where an annotation would say only jax.Array.
            docstring_options:
              warn_missing_types: false
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Quick start: index.md
  - Guide:
      - The model: model.md
      - Architecture: architecture.md
      - Results: results.md
      - Signals: signals.md
      - Planning: planning.md
      - Teach: teach.md
      - Fit: fit.md
      - Performance: performance.md
  - API reference:
      - api/index.md
      - Tasks and worlds: api/tasks.md
      - The learner families: api/learners.md
      - The run and the runner: api/runs.md
      - Sweeps and reports: api/sweeps.md
      - Teach and session logs: api/teach.md
      - Fit and diagnose: api/fit.md
      - The command line: api/cli.md
  - Changelog: changelog.md
