# pre-commit install   (then every commit runs these; `pre-commit run --all-files` runs them on the tree)
# The same checks as .ci/run, from the project's own virtual environment (the versions pinned in pyproject.toml).
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check (lint, import order)
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (refiner, metrics)
        entry: mypy
        language: system
        types: [python]
        files: ^(refiner|metrics)/
        pass_filenames: false
