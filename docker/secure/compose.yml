# Secure profile: TLS on the router's only endpoint, mutual TLS + user/password per component, and the
# router's access control (deny by default; see teleop/security.py and docs/deploy.md).
#
#   TELEOP_UID=$(id -u) teleop certs --out certs --mount /run/secrets      # once; certs/ is git-ignored
#   TELEOP_UID=$(id -u) docker compose -f docker/docker-compose.yml -f docker/secure/compose.yml up --build
#
# Each container sees only its own key, certificate and config (compose secrets, at /run/secrets/<name>);
# the CA's private key and the password dictionary's other entries never enter a component's container.
# Paths here are relative to docker/ (the first compose file's directory). The bundle's access control
# covers the rigs given to `teleop certs --rig` (default demo): keep TELEOP_RIG among them.
# The dashboard's page has no login of its own: here it is published on the host's loopback only.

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
    secrets: [ca.pem, dashboard.pem, dashboard.key, dashboard.json5]
    ports: !override ["127.0.0.1:8080:8080"]

secrets:
  ca.pem:
    file: ../certs/ca.pem
  router.pem:
    file: ../certs/router.pem
  router.key:
    file: ../certs/router.key
  passwords.txt:
    file: ../certs/passwords.txt
  router.json5:
    file: ../certs/router.json5
  master.pem:
    file: ../certs/master.pem
  master.key:
    file: ../certs/master.key
  master.json5:
    file: ../certs/master.json5
  slave.pem:
    file: ../certs/slave.pem
  slave.key:
    file: ../certs/slave.key
  slave.json5:
    file: ../certs/slave.json5
  channel.pem:
    file: ../certs/channel.pem
  channel.key:
    file: ../certs/channel.key
  channel.json5:
    file: ../certs/channel.json5
  recorder.pem:
    file: ../certs/recorder.pem
  recorder.key:
    file: ../certs/recorder.key
  recorder.json5:
    file: ../certs/recorder.json5
  dashboard.pem:
    file: ../certs/dashboard.pem
  dashboard.key:
    file: ../certs/dashboard.key
  dashboard.json5:
    file: ../certs/dashboard.json5
