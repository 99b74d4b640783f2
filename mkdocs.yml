site_name: ombrl
site_description: Offline model-based reinforcement learning with calibrated dynamics models, in JAX
docs_dir: docs
site_dir: site
use_directory_urls: true
strict: true
# the generator and the hook are Python, not pages
exclude_docs: |
  *.py

theme:
  name: material
  font: false            # no web fonts: the site builds and reads offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

plugins:
  - search
  - offline              # the built site/ works from the file system, search included
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]
            heading_level: 2

hooks:
  - docs/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.arithmatex:
      generic: true

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - guide/index.md
      - Datasets and behavior policies: guide/data.md
      - Dynamics models: guide/models.md
      - MOPO agents: guide/agents.md
      - Report and offline selection: guide/report.md
      - Sweeps, reproduce, clusters: guide/sweeps.md
  - Concepts: concepts.md
  - Experiments:
      - experiments/index.md
      - The study (Table 2): experiments/study.md
      - Model calibration: experiments/calibration.md
      - Stable agents: experiments/stable.md
      - The learning check: experiments/learning-check.md
  - Datasets: datasets.md
  - Benchmarks: benchmarks.md
  - Reliability: reliability.md
  - Reference:
      - Commands: reference/cli.md
      - Python API: reference/api.md
  - Development: development.md
