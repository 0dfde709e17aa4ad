# The documentation site: `mkdocs build --strict` (tests/test_docs_site.py builds it, so a
# broken link or a page missing from the navigation fails the suite); `mkdocs serve` to read it.
site_name: explorer
site_description: Safe, intelligible abstractions of CNN perception for vision-based control
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.tabs
    - navigation.sections
    - navigation.top
    - toc.follow
    - content.code.copy
  palette:
    scheme: default
    primary: indigo

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

# docs/network_size holds the scene and training files the perception-speed page's
# commands read; not pages.
exclude_docs: |
  network_size/

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting_started.md
  - Concepts:
      - The abstraction: concepts/abstraction.md
      - Invariant forms: concepts/invariants.md
      - Invariant certificates: certificates.md
      - What CBMC proves: concepts/cbmc.md
      - The closed loop: concepts/closed_loop.md
      - abstraction.json: concepts/abstraction_json.md
  - How-to:
      - Your own system: howto/own_system.md
      - Your own perception model: perception_adapters.md
      - Import samples from a CSV: howto/csv_import.md
      - Run on a Dask cluster: howto/dask.md
      - A new environment or scene: howto/scenes.md
      - Retrain the CNNs: howto/retrain.md
      - The operating envelope: envelope.md
      - Corner cases: corners.md
  - Reference:
      - Command line: reference/cli.md
      - Scales: reference/scales.md
      - Python API:
          - explorer.systems: reference/api/systems.md
          - explorer.abstraction: reference/api/abstraction.md
          - explorer.verify: reference/api/verify.md
          - explorer.closedloop: reference/api/closedloop.md
          - explorer.pipeline: reference/api/pipeline.md
          - explorer.perception: reference/api/perception.md
          - explorer.samples and explorer.data: reference/api/samples.md
  - Results:
      - The paper, reproduced: results.md
      - Beyond the paper: extensions.md
  - Performance:
      - Time and cost: performance.md
      - Perception speed: perception_speed.md
