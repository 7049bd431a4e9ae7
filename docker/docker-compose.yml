# The live rig as containers: one router and one container per component, all on one network.
#
#   docker compose -f docker/docker-compose.yml up --build          # dashboard on http://localhost:8080
#   TELEOP_SCENARIO=/scenarios/my.toml TELEOP_SCENARIO_DIR=$PWD/my-scenarios docker compose ... up
#   docker compose -f docker/docker-compose.yml down                # the recorder finishes its file
#   docker compose -f docker/docker-compose.yml cp recorder:/runs ./runs
#
# Settings (environment of `docker compose`, or an .env file next to this one):
#   TELEOP_SCENARIO      the scenario every component loads (default /scenarios/paper_loss2.toml)
#   TELEOP_SCENARIO_DIR  host directory mounted read-only at /scenarios (default: the shipped ones)
#   TELEOP_RIG           rig name, i.e. the key prefix teleop/<rig>/... (default demo)
#   TELEOP_RUNS          where the recorder's MCAP files go: a named volume (default runs) or a host path
#   TELEOP_UID           uid of the image's user (default 1000)
#
# Every component is a zenoh *client* of the router with one explicit endpoint (tcp/router:7447): no
# multicast scouting, and all traffic passes the router, which is where docker/secure/ enforces access
# control. tests/test_compose.py validates this file; tests/test_netns.py runs these same commands in
# one network namespace per service.
name: teleop

x-teleop: &teleop
  image: teleop:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      UID: "${TELEOP_UID:-1000}"
  init: true # a real PID 1 forwards SIGTERM to teleop and reaps children
  volumes:
    - ${TELEOP_SCENARIO_DIR:-../teleop/scenarios}:/scenarios:ro
  depends_on:
    router:
      condition: service_healthy
  networks: [bus]
  stop_grace_period: 20s

x-healthcheck: &healthcheck
  interval: 10s
  timeout: 8s
  start_period: 30s
  retries: 3

services:
  router:
    image: eclipse/zenoh:1.10.2
    # zenohd: the config holds the listen endpoint (tcp/0.0.0.0:7447), turns multicast off and puts
    # the REST admin API (the health check's probe) on the container's loopback only.
    command: ["-c", "/etc/zenoh/router.json5", "--no-multicast-scouting"]
    volumes:
      - ./zenoh/router.json5:/etc/zenoh/router.json5:ro
    networks: [bus]
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O /dev/null http://127.0.0.1:8000/@/local/router || exit 1"]
      <<: *healthcheck
      start_period: 5s
    restart: unless-stopped

  master:
    <<: *teleop
    command:
      - master
      - ${TELEOP_SCENARIO:-/scenarios/paper_loss2.toml}
      - --rig=${TELEOP_RIG:-demo}
      - --mode=client
      - --connect=tcp/router:7447
      - --wait-for=recorder,channel,slave  # t = 0 once the others are alive, as teleop up starts it
    healthcheck:
      test: ["CMD", "python", "/usr/local/lib/teleop/healthcheck.py", "--connect=tcp/router:7447",
             "--rig=${TELEOP_RIG:-demo}", "master"]
      <<: *healthcheck
    # a finished run (exit 0) stays finished; a crash is restarted and rejoins the rig's epoch
    restart: on-failure:3

  slave:
    <<: *teleop
    command:
      - slave
      - ${TELEOP_SCENARIO:-/scenarios/paper_loss2.toml}
      - --rig=${TELEOP_RIG:-demo}
      - --mode=client
      - --connect=tcp/router:7447
    healthcheck:
      test: ["CMD", "python", "/usr/local/lib/teleop/healthcheck.py", "--connect=tcp/router:7447",
             "--rig=${TELEOP_RIG:-demo}", "slave"]
      <<: *healthcheck
    restart: on-failure:3

  channel:
    <<: *teleop
    command:
      - channel
      - ${TELEOP_SCENARIO:-/scenarios/paper_loss2.toml}
      - --rig=${TELEOP_RIG:-demo}
      - --mode=client
      - --connect=tcp/router:7447
    healthcheck:
      test: ["CMD", "python", "/usr/local/lib/teleop/healthcheck.py", "--connect=tcp/router:7447",
             "--rig=${TELEOP_RIG:-demo}", "channel"]
      <<: *healthcheck
    restart: on-failure:3

  recorder:
    <<: *teleop
    command:
      - record
      - --out=/runs
      - --rig=${TELEOP_RIG:-demo}
      - --mode=client
      - --connect=tcp/router:7447
    volumes:
      - ${TELEOP_SCENARIO_DIR:-../teleop/scenarios}:/scenarios:ro
      - ${TELEOP_RUNS:-runs}:/runs
    healthcheck:
      test: ["CMD", "python", "/usr/local/lib/teleop/healthcheck.py", "--connect=tcp/router:7447",
             "--rig=${TELEOP_RIG:-demo}", "recorder"]
      <<: *healthcheck
    # `docker compose down` sends SIGINT and waits up to 60 s: the recorder closes its chunk and writes
    # the MCAP summary before it exits. Exit 0 means the file is complete, so it is not restarted then.
    stop_signal: SIGINT
    stop_grace_period: 60s
    restart: on-failure

  dashboard:
    <<: *teleop
    command:
      - dashboard
      - --scenario=${TELEOP_SCENARIO:-/scenarios/paper_loss2.toml}
      - --rig=${TELEOP_RIG:-demo}
      - --host=0.0.0.0
      - --port=8080
      - --mode=client
      - --connect=tcp/router:7447
    ports:
      - "8080:8080"
    healthcheck:
      test: ["CMD", "python", "/usr/local/lib/teleop/healthcheck.py", "--http=http://127.0.0.1:8080/"]
      <<: *healthcheck
    restart: unless-stopped

networks:
  bus: {}

volumes:
  runs: {}
