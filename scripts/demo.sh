#!/usr/bin/env bash
# The main demo on its defaults: set up .venv, then run the live rig — router, loss relay, master,
# slave, recorder and the web dashboard — on the paper's 2 % loss scenario until Ctrl-C.
# Extra arguments go to `teleop up` (e.g. --duration 30, --no-dashboard, another scenario).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/teleop up "$@"
