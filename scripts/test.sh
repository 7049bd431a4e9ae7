#!/usr/bin/env bash
# The whole check: set up .venv with test tools, lint, type-check, check the layers, run the test suite.
#   scripts/test.sh            everything
#   scripts/test.sh ARGS...    pytest ARGS only (after the same checks), e.g. tests/test_wave.py or -m 'not live'
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh --dev
.venv/bin/python scripts/warm_numba.py &  # numba's compiles once, on the other core while the linters run
warm=$!
trap 'kill "$warm" 2>/dev/null || true' EXIT  # and stopped if a check fails first
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy
.venv/bin/lint-imports --no-cache  # the layers of pyproject.toml [tool.importlinter]
wait "$warm"
trap - EXIT
if [ $# -gt 0 ]; then  # a chosen subset (e.g. a file, -k, -m): one run, in this process's order
  exec .venv/bin/python -m pytest -q "$@"
fi
# Two phases. Most tests on three workers (they mostly wait on the processes they start, so three keep
# the two cores busy); then the tests marked `rig` (a ticking 1 kHz rig whose timing or log they
# check), one at a time, so no other test's processes share the cores with them.
.venv/bin/python -m pytest -q -n 3 --dist worksteal -m "not rig"
.venv/bin/python -m pytest -q -m rig
