# The documentation site: `mkdocs build --strict` (tests/test_docs.py builds it too).
site_name: mtnftc
site_description: Adaptive fault-tolerant control of switched nonlinear systems with MTN approximators
docs_dir: docs
exclude_docs: |
  griffe_rst_roles.py
  studies/tables/
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorial: tutorial.ipynb
  - Scenario files: scenario-files.md
  - The paper and its errata: paper.md
  - Engines: engines.md
  - Controllers: controllers.md
  - Faults and fault detection: faults.md
  - Implementation effects: implementation.md
  - Controller study: controller-study.md
  - Sweeps: sweeps.md
  - Studies: studies.md
  - Tuning: tuning.md
  - Falsification: falsification.md
  - Export: export.md
  - Figures you can explore: interactive.md
  - MTN choices: mtn-choices.md
  - Reliability: reliability.md
  - Architecture: architecture.md
  - Command line: cli.md
  - Gallery: gallery.md
  - API reference:
      - Overview: api/index.md
      - Simulating: api/simulate.md
      - Scenarios: api/scenario.md
      - Scenario files: api/scenario-file.md
      - System blocks: api/blocks.md
      - Controller: api/controller.md
      - Results and metrics: api/result.md
      - Plots: api/plotting.md
      - Batches, sweeps and falsification: api/batch.md
      - Engines and cache: api/engines.md
      - Errors: api/errors.md
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - mkdocs-click
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/griffe_rst_roles.py:SphinxRolesAsCode
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_symbol_type_heading: true
            members_order: source
            filters: ["!^_"]
  - mkdocs-jupyter:
      include: ["tutorial.ipynb"]
      execute: false
      include_source: true
