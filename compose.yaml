# patrol on Docker: one Zenoh router, and every Python process as a client of it.
#
#   docker compose up --build        (or Debian's docker-compose 1.29: `docker-compose up --build`)
#   docker compose stop              SIGTERM to each service; the recorder closes logs/compose.mcap
#
# Air-gapped (no image registry): the router from the patrol image instead of eclipse/zenoh,
# the image built from a wheels/ folder (docs/deploy.md):
#   docker compose -f compose.yaml -f deploy/compose.airgap.yaml up --build
#
# - Explicit endpoints, no multicast: the router listens on tcp/0.0.0.0:7447 with
#   multicast scouting off; every service is `--mode client --connect tcp/router:7447`.
# - Clients wait for the router: each connect attempt times out after 1 s and the process
#   tries again every second until the router answers (patrol.runtime.process.open_session),
#   so the start order does not matter; depends_on only orders the first start.
# - SIGTERM: commands are in exec form and `init: true` puts tini in front as PID 1, which
#   forwards the signal to the Python process; stop_grace_period bounds the clean shutdown.
# - The router's port 7447 is published so a companion computer can join (docs/deploy.md).
# - live: the Foxglove bridge (README "Watching and steering live"). It binds 0.0.0.0 inside
#   its container so the published port reaches it, and the port is published on the host's
#   127.0.0.1 only: the Foxglove protocol has no authentication and the bridge forwards
#   operator requests. Publish it wider only on a trusted network.
# - Environment (defaults in brackets): PATROL_DURATION sim time [600 s], PATROL_SPEEDUP
#   [1], PATROL_LOGS host folder of the log [./logs], PATROL_IMAGE [patrol:0.1.0],
#   PATROL_ROUTER_PUBLISH host side of the router port [7447; e.g. 127.0.0.1: for a
#   free loopback port]. deploy/compose-test (CI) runs 120 s at 10x with these.
#
# tests/test_compose.py runs each Python service's command below as a local process
# (the router replaced by `patrol router` on a loopback port, as in the air-gapped
# override), so this file is the one source of truth for those commands. CI runs it
# for real with deploy/compose-test.

x-patrol: &patrol
  build: .
  image: "${PATROL_IMAGE:-patrol:0.1.0}"
  init: true
  stop_signal: SIGTERM
  stop_grace_period: 10s
  depends_on:
    - router
  restart: "no"

services:
  router:
    # The Zenoh router, at the version of the Python package (eclipse-zenoh 1.10.2).
    image: eclipse/zenoh:1.10.2
    init: true
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "${PATROL_ROUTER_PUBLISH:-7447}:7447/tcp"
    environment:
      RUST_LOG: info
    stop_grace_period: 5s

  sim:
    <<: *patrol
    command:
      - python
      - -m
      - sim
      - --scenario
      - paper
      - --speedup
      - "${PATROL_SPEEDUP:-1}"
      - --duration
      - "${PATROL_DURATION:-600}"
      - --seed
      - "1"
      # the clock starts once every other process is up (0 = wait for ever)
      - --wait
      - onboard/uav1
      - --wait
      - onboard/uav2
      - --wait
      - planner/planner
      - --wait
      - recorder/recorder
      - --wait-timeout
      - "0"
      - --mode
      - client
      - --connect
      - tcp/router:7447

  planner:
    <<: *patrol
    command:
      - python
      - -m
      - planner
      - --scenario
      - paper
      - --seed
      - "1"
      - --mode
      - client
      - --connect
      - tcp/router:7447

  uav1:
    <<: *patrol
    command:
      - python
      - -m
      - onboard
      - --uav
      - uav1
      - --scenario
      - paper
      - --link
      - sim
      - --mode
      - client
      - --connect
      - tcp/router:7447

  uav2:
    <<: *patrol
    command:
      - python
      - -m
      - onboard
      - --uav
      - uav2
      - --scenario
      - paper
      - --link
      - sim
      - --mode
      - client
      - --connect
      - tcp/router:7447

  recorder:
    <<: *patrol
    command:
      - python
      - -m
      - recorder
      - --scenario
      - paper
      - --duration
      - "${PATROL_DURATION:-600}"
      - --log
      - /data/logs/compose.mcap
      - --mode
      - client
      - --connect
      - tcp/router:7447
    volumes:
      - "${PATROL_LOGS:-./logs}:/data/logs"
    # Closing the MCAP file (summary, index) takes longer than the others' shutdown.
    stop_grace_period: 30s

  live:
    <<: *patrol
    command:
      - python
      - -m
      - live
      - --scenario
      - paper
      - --port
      - "8765"
      - --host
      - 0.0.0.0
      - --mode
      - client
      - --connect
      - tcp/router:7447
    ports:
      - "127.0.0.1:8765:8765/tcp"
