site_name: ctr-jax
site_description: >-
  A differentiable simulator for continuum robots (Cosserat rods, concentric-tube and
  tendon-driven robots) in JAX, after D. C. Rucker's dissertation.
docs_dir: docs
site_dir: site

# The hook and extension scripts and the theme overrides live beside the pages but
# are not pages.
exclude_docs: |
  /hooks/
  /overrides/

theme:
  name: material
  custom_dir: docs/overrides
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - navigation.footer
    - toc.follow
    - search.suggest
    - search.highlight
    - content.code.copy
  palette:
    - media: "(prefers-color-scheme: light)"
      scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: Light mode

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - def_list
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_css:
  - stylesheets/extra.css

extra_javascript:
  # MathJax's configuration, then MathJax itself. The build never fetches the CDN
  # script: it is only a <script src> in the rendered pages.
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - autorefs:
      resolve_closest: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/hooks/griffe_lazy_exports.py:LazyExports
            docstring_style: null
            show_source: false
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            line_length: 88
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            heading_level: 2
            merge_init_into_class: true
            show_if_no_docstring: true
            filters: ["!^_"]
            scoped_crossrefs: true
            relative_crossrefs: true
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false
      include_source: true
      allow_errors: false
      ignore_h1_titles: false
      # Converted notebooks are cached between builds; build/ is already git-ignored.
      cache_dir: build/mkdocs-jupyter

hooks:
  - docs/hooks/reference_tables.py
  - docs/hooks/site_files.py
  # Two broken cross-references in ctr_jax docstrings, reported as INFO until fixed.

watch:
  - ctr_jax
  - README.md
  - CHANGELOG.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Concepts:
      - The problem form: concepts/problem-form.md
      - Frames and units: concepts/frames-and-units.md
      - Robot files: concepts/robot-files.md
      - Convergence and failures: concepts/convergence.md
      - Actuation as data: concepts/actuation.md
      - Performance and pinning: concepts/performance.md
      - Writing a model: concepts/writing-a-model.md
  - Guides:
      - Solving from Python: guides/solving.md
      - Jacobians and compliance: guides/jacobians.md
      - Equilibria and stability: guides/equilibria.md
      - Workspace sampling: guides/workspace.md
      - Calibration: guides/calibration.md
      - Control and teleoperation: guides/control.md
      - Force sensing: guides/sensing.md
      - Dynamics: guides/dynamics.md
      - Benchmarks: guides/benchmarks.md
  - Command line: cli.md
  # Filled in by docs/hooks/site_files.py from the notebooks that exist.
  - Tutorials: tutorials.md
  - API reference:
      - api/index.md
      - Models: api/models.md
      - Writing models: api/model-protocol.md
      - Solving: api/solving.md
      - Jacobians: api/jacobians.md
      - Loads: api/loads.md
      - Robot files: api/robot-files.md
      - Equilibria and stability: api/equilibria.md
      - Workspace: api/workspace.md
      - Calibration: api/calibration.md
      - Control and sensing: api/control-sensing.md
      - Dynamics: api/dynamics.md
      - Plotting: api/plotting.md
      - Utilities: api/utilities.md
  - Design notes:
      - Architecture: design-notes/architecture.md
      - Concentric-tube core changes: design-notes/concentric-core-changes.md
      - Jacobians core changes: design-notes/jacobians-core-changes.md
      - Speed: design-notes/speed-changes.md
      - Workspace sampling: design-notes/workspace-changes.md
      - Workspace store and executors: design-notes/workspace-store.md
      - Sensing and control: design-notes/sensing-and-control-changes.md
      - Dynamics: design-notes/dynamics.md
      - Stability: design-notes/stability.md
  - Changelog: changelog.md
