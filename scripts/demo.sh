#!/usr/bin/env bash
# The main demo on its defaults: set up .venv, then run the paper's 2 % loss teleoperator.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/teleop demo "$@"
