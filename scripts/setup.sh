#!/usr/bin/env bash
# Idempotent set-up: creates .venv in the repo root and installs teleop into it, every distribution
# at its version in requirements.lock (pip, the build backend, the dependencies; scripts/lock.sh
# refreshes the lock from pyproject.toml), so what it installs does not depend on the registry's day.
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
lock=requirements.lock
stale() { [ ! -f "$1" ] || [ pyproject.toml -nt "$1" ] || [ $lock -nt "$1" ]; }
stamp=.venv/.teleop-installed-$dev
if [ $dev = 0 ] && ! stale .venv/.teleop-installed-1; then
  stamp=.venv/.teleop-installed-1  # the --dev install holds the runtime one
fi
if stale "$stamp"; then
  # pip and the build backend ([build-system] requires) first, at their locked versions; the editable
  # build of teleop then runs with that backend (--no-build-isolation), not the registry's newest.
  mapfile -t build_reqs < <(.venv/bin/python -c \
    'import tomllib; print("\n".join(tomllib.load(open("pyproject.toml", "rb"))["build-system"]["requires"]))')
  .venv/bin/python -m pip install -q -c $lock pip "${build_reqs[@]}"
  target=.
  [ $dev = 1 ] && target='.[dev]'
  .venv/bin/python -m pip install -q -c $lock --no-build-isolation -e "$target"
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
