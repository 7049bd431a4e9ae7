#!/usr/bin/env bash
# Idempotent set-up: creates .venv in the repo root and installs teleop into it.
#   scripts/setup.sh          runtime only
#   scripts/setup.sh --dev    plus test tools and Debian's chromium (for the dashboard browser test)
set -euo pipefail
cd "$(dirname "$0")/.."
dev=0
[ "${1:-}" = "--dev" ] && dev=1
py=${PYTHON:-python3}
if ! "$py" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "error: python >= 3.11 required, found $("$py" --version 2>&1)" >&2
  exit 2
fi
if [ ! -x .venv/bin/python ]; then
  "$py" -m venv .venv
fi
stamp=.venv/.teleop-installed-$dev
if [ $dev = 0 ] && [ -f .venv/.teleop-installed-1 ] && [ ! pyproject.toml -nt .venv/.teleop-installed-1 ]; then
  stamp=.venv/.teleop-installed-1  # the --dev install holds the runtime one
fi
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  if [ $dev = 1 ]; then
    .venv/bin/python -m pip install -q -e '.[dev]'
  else
    .venv/bin/python -m pip install -q -e .
  fi
  # Compile the numba kernels once now (≈ 20–40 s) so the first run or test does not pay for it.
  .venv/bin/teleop sim paper_loss2 --duration 0.05 >/dev/null
  touch "$stamp"
fi
if [ $dev = 1 ] && ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    echo "installing Debian's chromium for the dashboard browser test" >&2
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
      || echo "warning: could not install chromium; browser tests will be skipped" >&2
  else
    echo "warning: chromium missing and not root; browser tests will be skipped (sudo apt-get install chromium)" >&2
  fi
fi
