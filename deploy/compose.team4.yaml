# Four helicopters instead of two: one onboard service per vehicle of the scenario.
#
#   docker compose -f compose.yaml -f deploy/compose.team4.yaml up --build
#   (air-gapped: add -f deploy/compose.airgap.yaml)
#
# To fly another team, copy this file: every process gets the scenario (here the shipped
# `team4`), there is one uavN service per vehicle id of the scenario, and the sim waits for
# each of them (--wait onboard/uavN) before its clock starts. Keep the other arguments as
# compose.yaml has them; compose replaces a service's command list as a whole.
# The secure profile: secure-init issues an identity to every UAV (PATROL_UAVS; with
# --keep an existing profile keeps its CA and the identities it has), each new uavN gets
# its own volume secure-uavN, mounted read-only at /secure in its service only.
x-team: &team
  image: "${PATROL_IMAGE:-patrol:0.1.0}"
  init: true
  stop_signal: SIGTERM
  stop_grace_period: 10s
  depends_on:
    secure-init:
      condition: service_completed_successfully
    router:
      condition: service_started
  environment:
    PATROL_SECURE: /secure
    PATROL_ZENOH_CONNECT: tls/router:7447
  restart: "no"

services:
  secure-init:
    environment:
      PATROL_UAVS: uav1,uav2,uav3,uav4
    volumes:
      - secure-uav3:/secure/uav3
      - secure-uav4:/secure/uav4
  sim:
    command: [python, -m, sim, --scenario, team4, --speedup, "${PATROL_SPEEDUP:-1}",
              --duration, "${PATROL_DURATION:-600}",
              --wait, onboard/uav1, --wait, onboard/uav2, --wait, onboard/uav3,
              --wait, onboard/uav4, --wait, planner/planner, --wait, recorder/recorder,
              --wait-timeout, "0"]
  planner:
    command: [python, -m, planner, --scenario, team4, --wait, recorder/recorder,
              --wait-timeout, "0"]
  recorder:
    command: [python, -m, recorder, --scenario, team4, --duration, "${PATROL_DURATION:-600}",
              --log, /data/logs/compose.mcap]
  live:
    command: [python, -m, live, --scenario, team4, --port, "8765", --host, 0.0.0.0]
  uav1:
    command: [python, -m, onboard, --uav, uav1, --scenario, team4, --link, sim]
  uav2:
    command: [python, -m, onboard, --uav, uav2, --scenario, team4, --link, sim]
  uav3:
    <<: *team
    command: [python, -m, onboard, --uav, uav3, --scenario, team4, --link, sim]
    volumes:
      - secure-uav3:/secure:ro
  uav4:
    <<: *team
    command: [python, -m, onboard, --uav, uav4, --scenario, team4, --link, sim]
    volumes:
      - secure-uav4:/secure:ro

volumes:
  secure-uav3:
  secure-uav4:
