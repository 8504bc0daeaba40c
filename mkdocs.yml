site_name: jaxpalp
site_description: JAX / NumPyro toolkit for autonomous robotic palpation with a variable-stiffness probe
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  /hooks/
hooks:
  - docs/hooks/site.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - docs/hooks/griffe_names.py:SplitParameterNames
            docstring_options:
              # an argument without a type in its docstring takes its annotation, or none
              warn_missing_types: false
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: false
            separate_signature: false
            merge_init_into_class: true
            show_if_no_docstring: false
            show_submodules: false

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The lab's path: lab.md
  - Guides:
      - The core API: guide.md
      - Calibration: calibration.md
      - Likelihood models: models.md
      - Transfer to a new tissue: transfer.md
      - The rig link: rig.md
      - Live view and MCAP: view.md
      - ROS 2 and Foxglove: ros2.md
      - Surveying a specimen: survey.md
      - Tactile localisation: tactile.md
      - Distributed evaluation: distributed.md
      - Evaluation: evaluation.md
  - Reference:
      - Command line: cli.md
      - File formats and the wire protocol: formats.md
      - Equations and functions: equations.md
      - Architecture and conventions: design.md
  - API reference: []
  - Results: results.md
