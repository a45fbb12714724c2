site_name: needle-ompl
site_description: Force-aware motion planning for bevel-tip steerable needles on OMPL
docs_dir: docs
site_dir: site
use_directory_urls: false

theme:
  name: material
  font: false          # no Google fonts: the site renders offline
  features:
    - navigation.sections
    - content.code.copy

hooks:
  - scripts/docs_hooks.py

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [build/docs-src]   # laid out by scripts/docs_hooks.py
          options:
            docstring_style: null
            show_source: false
            show_root_heading: false
            show_submodules: false
            members_order: source
            heading_level: 2
            extensions:
              - scripts/docs_griffe.py:SphinxRoles

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - A tour: tour.md
  - Planning: planning.md
  - Viewing: viewing.md
  - Simulation and risk: simulation.md
  - Driving a needle (OpenIGTLink): live.md
  - Fitting the force model: fitting.md
  - Scenes, anatomy and CT: anatomy.md
  - Exporting to 3D Slicer: slicer.md
  - The force model: force-model.md
  - File formats: formats.md
  - Studies: studies.md
  - Performance: performance.md
  - Plugins: plugins.md
  - Troubleshooting: troubleshooting.md
  - Commands: []
  - Python API:
      - Overview: python-api.md
