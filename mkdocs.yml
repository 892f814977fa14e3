# The reference of maglev-opt (the README is the quick start). `.venv/bin/mkdocs serve` shows it;
# tests/test_docs.py builds it with `mkdocs build --strict` (every warning below fails the build).
site_name: maglev-opt
site_description: Levitation-control design for an EMS maglev train
docs_dir: docs
site_dir: site
theme:
  name: mkdocs
  highlightjs: false
use_directory_urls: false
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Problem files: problem-files.md
  - Modes and slips: modes.md
  - CLI reference: cli.md
  - Python API: python-api.md
  - Tuning: tuning.md
  - Certificates: certificates.md
  - The vehicle: vehicle.md
  - Digital controller and C: export.md
  - Outputs and results: results.md
  - Speed: speed.md
  - Data flow and packages: architecture.md
