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
  - The rig as a service: service.md
  - Road friendliness: road-friendliness.md
  - Test programmes: programmes.md
  - Reference:
      - The vehicle model: model.md
      - Units and signs: conventions.md
      - Drive-file iteration: iteration.md
      - Safety: safety.md
      - File formats: formats.md
      - Live monitoring: monitoring.md
      - The command line: cli.md
      - Architecture: architecture.md
  - Measured figures:
      - Iteration on the example: notes/iterate-judged.md
      - Iteration on a matrix of rigs: notes/iterate-matrix.md
      - MCAP input and output: notes/mcap-io.md
      - The real-time process: notes/realtime-process.md
