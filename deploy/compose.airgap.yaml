# Air-gapped override: the Zenoh router from the patrol image (`patrol router`, a
# zenoh-python session in router mode that takes zenohd's flags) in place of
# eclipse/zenoh, which cannot be pulled without a registry.
#
#   deploy/wheels                     # where the package index is reachable: wheels/*.whl
#   docker compose -f compose.yaml -f deploy/compose.airgap.yaml up --build
#
# Only the program changes (entrypoint): the arguments stay compose.yaml's router command,
# zenohd's flags (`--config /secure/zenoh.json5` in the secure profile, the plain-TCP
# `--listen ...` of deploy/compose.insecure.yaml), so this override combines with either.
# Paths are relative to compose.yaml's folder (the project directory).
services:
  router:
    image: "${PATROL_IMAGE:-patrol:0.1.0}"
    build: .
    entrypoint: ["patrol", "router"]
    stop_signal: SIGTERM
