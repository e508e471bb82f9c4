# The documentation as a site: `pip install -e ".[docs]" && mkdocs build --strict`
# (warnings fail the build: a broken link or anchor, a page left out of the nav).
site_name: rigctl
site_description: Controller for two-post servohydraulic shaker rigs
docs_dir: docs
site_dir: site
theme:
  name: mkdocs
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - def_list
  - fenced_code
nav:
  - Home: index.md
  - User guide: user-guide.md
  - Bring-up of a real rig: bring-up.md
  - Python API: api.md
  - Reference:
      - The vehicle model: model.md
      - Units and signs: conventions.md
      - Drive-file iteration: iteration.md
      - Safety: safety.md
      - File formats: formats.md
      - Live monitoring: monitoring.md
      - Architecture: architecture.md
