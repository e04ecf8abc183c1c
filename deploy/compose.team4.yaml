# Four helicopters instead of two: one onboard service per vehicle of the scenario.
#
#   docker compose -f compose.yaml -f deploy/compose.team4.yaml up --build
#   (air-gapped: add -f deploy/compose.airgap.yaml)
#
# To fly another team, copy this file: every process gets the scenario (here the shipped
# `team4`), there is one uavN service per vehicle id of the scenario, and the sim waits for
# each of them (--wait onboard/uavN) before its clock starts. Keep the other arguments as
# compose.yaml has them; compose replaces a service's command list as a whole.
x-team: &team
  image: "${PATROL_IMAGE:-patrol:0.1.0}"
  init: true
  stop_signal: SIGTERM
  stop_grace_period: 10s
  depends_on:
    - router
  restart: "no"

services:
  sim:
    command: [python, -m, sim, --scenario, team4, --speedup, "${PATROL_SPEEDUP:-1}",
              --duration, "${PATROL_DURATION:-600}",
              --wait, onboard/uav1, --wait, onboard/uav2, --wait, onboard/uav3,
              --wait, onboard/uav4, --wait, planner/planner, --wait, recorder/recorder,
              --wait-timeout, "0", --mode, client, --connect, tcp/router:7447]
  planner:
    command: [python, -m, planner, --scenario, team4, --mode, client,
              --connect, tcp/router:7447]
  recorder:
    command: [python, -m, recorder, --scenario, team4, --duration, "${PATROL_DURATION:-600}",
              --log, /data/logs/compose.mcap, --mode, client, --connect, tcp/router:7447]
  live:
    command: [python, -m, live, --scenario, team4, --port, "8765", --host, 0.0.0.0,
              --mode, client, --connect, tcp/router:7447]
  uav1:
    command: [python, -m, onboard, --uav, uav1, --scenario, team4, --link, sim,
              --mode, client, --connect, tcp/router:7447]
  uav2:
    command: [python, -m, onboard, --uav, uav2, --scenario, team4, --link, sim,
              --mode, client, --connect, tcp/router:7447]
  uav3:
    <<: *team
    command: [python, -m, onboard, --uav, uav3, --scenario, team4, --link, sim,
              --mode, client, --connect, tcp/router:7447]
  uav4:
    <<: *team
    command: [python, -m, onboard, --uav, uav4, --scenario, team4, --link, sim,
              --mode, client, --connect, tcp/router:7447]
