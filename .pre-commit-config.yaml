# Before each commit (`pre-commit install`), the formatting and lint checks `make test` starts
# with: `make lint` (rustfmt, clippy -D warnings, ruff check and format). A local hook: it runs
# the tools this repository installs itself, so nothing is downloaded.
repos:
  - repo: local
    hooks:
      - id: make-lint
        name: make lint (rustfmt, clippy, ruff)
        entry: make -s lint
        language: system
        pass_filenames: false
        types_or: [rust, python, toml]
