# Air-gapped override: the Zenoh router from the patrol image (`patrol router`, a
# zenoh-python session in router mode, same flags as the official image's zenohd)
# in place of eclipse/zenoh, which cannot be pulled without a registry.
#
#   deploy/wheels                     # where the package index is reachable: wheels/*.whl
#   docker compose -f compose.yaml -f deploy/compose.airgap.yaml up --build
#
# Paths are relative to compose.yaml's folder (the project directory).
services:
  router:
    image: "${PATROL_IMAGE:-patrol:0.1.0}"
    build: .
    command: ["patrol", "router", "--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    stop_signal: SIGTERM
