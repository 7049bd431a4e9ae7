# Secure profile: TLS on the router's only endpoint, mutual TLS + user/password per component, and the
# router's access control (deny by default; see shared/runtime/security.py and docs/deploy.md).
#
#   .venv/bin/teleop certs --out certs/compose --mount /run/secrets        # once; certs/ is git-ignored
#   TELEOP_UID=$(id -u) docker compose -f docker/docker-compose.yml -f docker/secure/compose.yml up --build
#
# Each container sees only its own key, certificate and config (compose secrets, at /run/secrets/<name>);
# the CA's private key and the password dictionary never enter a component's container. Compose mounts
# secrets with the files' own owner and mode (0600): the image's user (uid TELEOP_UID) must own them,
# so run `teleop certs` as that user.
# Paths here are relative to docker/ (the first compose file's directory). The bundle's access control
# covers the rigs given to `teleop certs --rig` (default demo): keep TELEOP_RIG among them.
# The dashboard's page: viewing is open, its controls unlock with the operator password
# (certs/compose/operator-password.txt; the container gets only its hash). It is published on the host's
# loopback only, as plain HTTP: reach it from elsewhere through an SSH tunnel (docs/deploy.md).

x-secure-healthcheck: &healthcheck
  interval: 10s
  timeout: 8s
  start_period: 30s
  retries: 3

services:
  router:
    command: ["-c", "/run/secrets/router.json5", "--no-multicast-scouting"]
    volumes: !reset []
    secrets: [ca.pem, router.pem, router.key, passwords.txt, router.json5]

  master:
    command:
      - master
      - ${TELEOP_SCENARIO:-/scenarios/paper_loss2.toml}
      - --rig=${TELEOP_RIG:-demo}
      - --mode=client
      - --connect=tls/router:7447
      - --zenoh-config=/run/secrets/master.json5
    secrets: [ca.pem, master.pem, master.key, master.json5]
    healthcheck:
      test: ["CMD", "python", "/usr/local/lib/teleop/healthcheck.py", "--connect=tls/router:7447",
             "--zenoh-config=/run/secrets/master.json5", "--rig=${TELEOP_RIG:-demo}", "master"]
      <<: *healthcheck

  slave:
    command:
      - slave
      - ${TELEOP_SCENARIO:-/scenarios/paper_loss2.toml}
      - --rig=${TELEOP_RIG:-demo}
      - --mode=client
      - --connect=tls/router:7447
      - --zenoh-config=/run/secrets/slave.json5
    secrets: [ca.pem, slave.pem, slave.key, slave.json5]
    healthcheck:
      test: ["CMD", "python", "/usr/local/lib/teleop/healthcheck.py", "--connect=tls/router:7447",
             "--zenoh-config=/run/secrets/slave.json5", "--rig=${TELEOP_RIG:-demo}", "slave"]
      <<: *healthcheck

  channel:
    command:
      - channel
      - ${TELEOP_SCENARIO:-/scenarios/paper_loss2.toml}
      - --rig=${TELEOP_RIG:-demo}
      - --mode=client
      - --connect=tls/router:7447
      - --zenoh-config=/run/secrets/channel.json5
    secrets: [ca.pem, channel.pem, channel.key, channel.json5]
    healthcheck:
      test: ["CMD", "python", "/usr/local/lib/teleop/healthcheck.py", "--connect=tls/router:7447",
             "--zenoh-config=/run/secrets/channel.json5", "--rig=${TELEOP_RIG:-demo}", "channel"]
      <<: *healthcheck

  recorder:
    command:
      - record
      - --out=/runs
      - --rig=${TELEOP_RIG:-demo}
      - --mode=client
      - --connect=tls/router:7447
      - --zenoh-config=/run/secrets/recorder.json5
    secrets: [ca.pem, recorder.pem, recorder.key, recorder.json5]
    healthcheck:
      test: ["CMD", "python", "/usr/local/lib/teleop/healthcheck.py", "--connect=tls/router:7447",
             "--zenoh-config=/run/secrets/recorder.json5", "--rig=${TELEOP_RIG:-demo}", "recorder"]
      <<: *healthcheck

  dashboard:
    command:
      - dashboard
      - --scenario=${TELEOP_SCENARIO:-/scenarios/paper_loss2.toml}
      - --host=0.0.0.0
      - --port=8080
      - --rig=${TELEOP_RIG:-demo}
      - --mode=client
      - --connect=tls/router:7447
      - --zenoh-config=/run/secrets/dashboard.json5
      - --operator-hash=/run/secrets/operator.hash
    secrets: [ca.pem, dashboard.pem, dashboard.key, dashboard.json5, operator.hash]
    ports: !override ["127.0.0.1:8080:8080"]

secrets:
  ca.pem:
    file: ../certs/compose/ca.pem
  router.pem:
    file: ../certs/compose/router.pem
  router.key:
    file: ../certs/compose/router.key
  passwords.txt:
    file: ../certs/compose/passwords.txt
  router.json5:
    file: ../certs/compose/router.json5
  master.pem:
    file: ../certs/compose/master.pem
  master.key:
    file: ../certs/compose/master.key
  master.json5:
    file: ../certs/compose/master.json5
  slave.pem:
    file: ../certs/compose/slave.pem
  slave.key:
    file: ../certs/compose/slave.key
  slave.json5:
    file: ../certs/compose/slave.json5
  channel.pem:
    file: ../certs/compose/channel.pem
  channel.key:
    file: ../certs/compose/channel.key
  channel.json5:
    file: ../certs/compose/channel.json5
  recorder.pem:
    file: ../certs/compose/recorder.pem
  recorder.key:
    file: ../certs/compose/recorder.key
  recorder.json5:
    file: ../certs/compose/recorder.json5
  dashboard.pem:
    file: ../certs/compose/dashboard.pem
  dashboard.key:
    file: ../certs/compose/dashboard.key
  dashboard.json5:
    file: ../certs/compose/dashboard.json5
  operator.hash:
    file: ../certs/compose/operator.hash
