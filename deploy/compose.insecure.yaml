# DEVELOPMENT ONLY: compose.yaml without the secure profile. Plain TCP, no authentication,
# no encryption, no access control: anyone who reaches the router's port can steer a
# helicopter, fake a pose or change the patrol (README "Security"). Never on a base.
#
#   docker compose -f compose.yaml -f deploy/compose.insecure.yaml up --build
#   (air-gapped: add -f deploy/compose.airgap.yaml; deploy/compose-test runs both)
#
# The router listens on tcp/0.0.0.0:7447 with multicast scouting off; every service is
# `--mode client --connect tcp/router:7447` (as environment, PATROL_ZENOH_MODE and
# PATROL_ZENOH_CONNECT; PATROL_SECURE empty turns the profile off). secure-init writes
# nothing and says so; the identity volumes stay mounted and unused. Compose merges a
# service's environment by variable, so the services' commands stay compose.yaml's. Not
# with deploy/compose.team4.yaml (its uav3 and uav4 are not listed here and would stay
# secure): four UAVs without security is `patrol up --scenario team4`.
x-insecure: &insecure
  PATROL_SECURE: ""
  PATROL_ZENOH_MODE: client
  PATROL_ZENOH_CONNECT: tcp/router:7447

services:
  secure-init:
    command:
      - python
      - -c
      - "print('secure-init: insecure development profile (deploy/compose.insecure.yaml): plain TCP, no authentication, no access control', flush=True)"
  router:
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
  sim:
    environment: *insecure
  planner:
    environment: *insecure
  uav1:
    environment: *insecure
  uav2:
    environment: *insecure
  recorder:
    environment: *insecure
  live:
    environment: *insecure
