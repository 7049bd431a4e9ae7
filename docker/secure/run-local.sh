#!/usr/bin/env bash
# The secure profile without containers: router, recorder, relay, slave, master (and the dashboard) on
# this machine, each a zenoh client of a TLS router with its own certificate and password, under the
# router's access control. The same bundle layout and the same commands as docker/secure/compose.yml.
#
#   docker/secure/run-local.sh [SCENARIO] [--duration S]     (from the repo root; Ctrl-C stops it all)
#
# Environment: TELEOP_PORT (router port, default 7447), TELEOP_RIG (default demo), TELEOP_CERTS (bundle
# directory, default certs/local; created by `teleop certs` on first use), TELEOP_DASHBOARD=0 to skip it.
set -euo pipefail
cd "$(dirname "$0")/../.."
teleop=.venv/bin/teleop
scenario=${1:-paper_loss2}
shift || true
port=${TELEOP_PORT:-7447}
rig=${TELEOP_RIG:-demo}
certs=${TELEOP_CERTS:-certs/local}
endpoint="tls/127.0.0.1:$port"
# The bundle's router config and access control are made for one rig and one endpoint: remake it
# when they change (a bundle for rig demo would silently drop every message of rig other), and when it
# has no operator.hash (a bundle older than the dashboard's lock, with older access rules too).
made_for="$rig $endpoint"
if [ ! -f "$certs/ca.pem" ] || [ ! -f "$certs/operator.hash" ] || [ "$(cat "$certs/made-for" 2>/dev/null)" != "$made_for" ]; then
  [ -f "$certs/ca.pem" ] && echo "run-local: $certs was made for '$(cat "$certs/made-for" 2>/dev/null)'$( [ -f "$certs/operator.hash" ] || echo ' without operator.hash'); remaking it for '$made_for'" >&2
  "$teleop" certs --out "$certs" --listen "$endpoint" --rig "$rig" --server-name localhost --server-name 127.0.0.1 --force
  echo "$made_for" > "$certs/made-for"
fi
bus=(--rig "$rig" --mode client --connect "$endpoint")
pids=()
stop() {
  # sites, relay and dashboard first, then the recorder (it finishes its file), then the router
  for pid in "${pids[@]:2}"; do kill -TERM "$pid" 2>/dev/null || true; done
  for pid in "${pids[@]:2}"; do wait "$pid" 2>/dev/null || true; done
  kill -INT "${pids[1]}" 2>/dev/null || true; wait "${pids[1]}" 2>/dev/null || true
  kill -TERM "${pids[0]}" 2>/dev/null || true; wait "${pids[0]}" 2>/dev/null || true
}
trap stop EXIT
trap 'exit 130' INT TERM
"$teleop" router --zenoh-config "$certs/router.json5" & pids+=($!)
sleep 1
"$teleop" record --out runs "${bus[@]}" --zenoh-config "$certs/recorder.json5" & pids+=($!)
"$teleop" channel "$scenario" "$@" "${bus[@]}" --zenoh-config "$certs/channel.json5" & pids+=($!)
"$teleop" slave "$scenario" "$@" "${bus[@]}" --zenoh-config "$certs/slave.json5" & pids+=($!)
if [ "${TELEOP_DASHBOARD:-1}" != 0 ]; then
  echo "run-local: the dashboard's controls unlock with the password in $certs/operator-password.txt" >&2
  "$teleop" dashboard --scenario "$scenario" "${bus[@]}" --zenoh-config "$certs/dashboard.json5" \
    --operator-hash "$certs/operator.hash" & pids+=($!)
fi
sleep 1
"$teleop" master "$scenario" "$@" "${bus[@]}" --zenoh-config "$certs/master.json5" & pids+=($!)
# wait for the master (it ends a --duration run), then stop the others in order
wait "${pids[-1]}"
