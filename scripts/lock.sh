#!/usr/bin/env bash
# Refresh requirements.lock, the one pinned set-up of teleop: resolve, fresh from pyproject.toml and
# the registry, the complete closure of the runtime dependencies, the `dev` extra, the build backend
# ([build-system] requires) and pip, and write it as sorted `name==version` lines (teleop excluded).
#   scripts/lock.sh        run after editing dependencies in pyproject.toml, then scripts/setup.sh --dev
# Resolves in a throw-away venv with $PYTHON (default python3; use the Python of docker/Dockerfile,
# 3.11 on Linux, since markers are evaluated for it) and pip's configuration of this machine.
set -euo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-python3}
if ! "$py" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "error: python >= 3.11 required, found $("$py" --version 2>&1)" >&2
  exit 2
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$py" -m venv "$tmp/venv"
vpy=$tmp/venv/bin/python
"$vpy" -m pip install -q --upgrade pip
mapfile -t build_reqs < <("$vpy" -c 'import tomllib; print("\n".join(tomllib.load(open("pyproject.toml", "rb"))["build-system"]["requires"]))')
# A dry run installs nothing; preparing the metadata of `.` only rewrites teleop.egg-info (ignored by git).
"$vpy" -m pip install -q --dry-run --ignore-installed --report "$tmp/report.json" '.[dev]' "${build_reqs[@]}" pip
"$vpy" - "$tmp/report.json" requirements.lock <<'EOF'
"""Write the lock from pip's installation report: one `name==version` line per resolved dist."""

import json
import platform
import re
import sys

report, out = sys.argv[1], sys.argv[2]
pins = {}
for item in json.load(open(report))["install"]:
    name = re.sub(r"[-_.]+", "-", item["metadata"]["name"]).lower()
    if name != "teleop":
        pins[name] = item["metadata"]["version"]
header = [
    "# The complete, pinned set-up of teleop: runtime dependencies, the `dev` extra, the build backend",
    "# and pip, resolved fresh from pyproject.toml by scripts/lock.sh for CPython "
    f"{platform.python_version()} on {platform.system()} {platform.machine()}.",
    "# scripts/setup.sh and docker/Dockerfile install with it (pip install -c requirements.lock ...).",
    "# Do not edit by hand; refresh after changing pyproject.toml: scripts/lock.sh",
]
with open(out, "w") as f:
    f.write("\n".join([*header, *(f"{n}=={v}" for n, v in sorted(pins.items()))]) + "\n")
print(f"wrote {out} ({len(pins)} pins)")
EOF
