site_name: jgsmc
site_description: A JAX-differentiable simulator for tuning robot-manipulator controllers
docs_dir: docs
site_dir: site
strict: true

# Offline build: no plugin or theme feature below fetches anything at build time.
theme:
  name: material
  font: false            # no Google Fonts: the site uses the system fonts
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: light mode

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # Prose docstrings: types live in the signatures, and some Args entries
              # name several parameters at once (jgsmc.montecarlo.simulate).
              warn_missing_types: false
              warn_unknown_params: false
              returns_multiple_items: false   # a Returns: paragraph is one value, not one per line
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Configuration reference: config.md
  - Command line: cli.md
  - Architecture: architecture.md
  - Any serial arm: arms.md
  - Your own laws and arms: extending.md
  - Paper notes: paper-notes.md
  - Results:
      - Reproduction: reproduction.md
      - Robustness: robustness.md
      - Tuning: tuning.md
      - Worst case: worst-case.md
      - Performance: performance.md
  - API reference:
      - Rollout: api/rollout.md
      - Simulation options: api/sim.md
      - "XLA:CPU loops": api/xla-cpu.md
      - Plants: api/plants.md
      - 3-D chains: api/chains.md
      - Controllers: api/controllers.md
      - "Protocols: laws and arms": api/protocols.md
      - Scenario: api/scenario.md
      - Monte-Carlo: api/montecarlo.md
      - Distributions: api/distributions.md
      - Worst case: api/worstcase.md
      - "Tuning: loss": api/tuning-loss.md
      - "Tuning: optimiser loop": api/tuning-optimize.md
      - "Tuning: parameters": api/tuning-params.md
      - "Tuning: problem and comparison": api/tuning-problem.md
