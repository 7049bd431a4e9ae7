#!/usr/bin/env bash
# The whole check: set up .venv with test tools, lint, type-check, check the layers, run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh --dev
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy
.venv/bin/lint-imports --no-cache  # the layers of pyproject.toml [tool.importlinter]
.venv/bin/python -m pytest -q "$@"
