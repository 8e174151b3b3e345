site_name: apexdp-opt
site_description: Maximum safe speed along a fixed racing line, cross-validated and certified
repo_url: ""
docs_dir: docs
strict: true
nav:
  - Home: index.md
  - The model: model.md
  - Certificates: certificates.md
  - The lap-time problem: lap.md
  - The continuous limit: limit.md
  - The line itself: line.md
  - The lines study: lines-results.md
  - Cars as tables: tables.md
  - The report: report.md
  - The command line: cli.md
  - Python API: api.md
  - Reference: reference.md
  - Methods: methods.md
  - Benchmarks: benchmarks.md
  - Layout: layout.md
theme:
  name: readthedocs
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            docstring_style: sphinx
            members_order: source
            show_if_no_docstring: false
            filters: ["!^_"]
markdown_extensions:
  - tables
  - toc:
      permalink: true
