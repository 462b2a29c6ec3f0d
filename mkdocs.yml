site_name: jaxfield
site_description: Smooth, collision-free feedback vector fields over cell decompositions, in JAX
docs_dir: docs

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections

nav:
  - Getting started: index.md
  - Maps (environments): environment.md
  - How the field is built: field.md
  - Higher dimensions: higher-dimensions.md
  - Guarantees: guarantees.md
  - Reliability: reliability.md
  - Scale and multi-device: scale.md
  - Tuning path quality: tuning.md
  - Curved obstacles (CAD): cad.md
  - Nonholonomic geometry: nonholonomic.md
  - Wheeled robots: wheeled-robots.md
  - Command line: cli.md
  - API reference: api.md
  - Architecture (contributors): architecture.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            merge_init_into_class: true
