# One image for every Python service of compose.yaml (sim, planner, onboard, recorder, live)
# and, on an air-gapped site, for the router too (`patrol router`, deploy/compose.airgap.yaml).
#   docker build -t patrol:0.1.0 .      (compose.yaml builds it for you: `docker compose up --build`)
#
# Two ways to install, chosen by what the build context holds:
# - wheels/ empty (a fresh clone): `pip install .[live]` from the package index.
# - wheels/*.whl (`deploy/wheels` on a machine that reaches the index): `pip install --no-index`
#   from those files only; `docker build --network none` then succeeds (what deploy/compose-test does).
# The base is the official python:3.11-slim; where no registry is reachable, deploy/base-image
# builds a stand-in of that name from Debian's packages (bookworm's python3 is 3.11 too).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
# Only what `pip install .` needs (see .dockerignore); one COPY per package of pyproject.toml.
COPY pyproject.toml README.md ./
COPY wheels ./wheels
COPY patrol ./patrol
COPY onboard ./onboard
COPY planner ./planner
COPY sim ./sim
COPY recorder ./recorder
COPY live ./live
# the live extra: the Foxglove bridge (compose service live); the secure extra: cryptography,
# for `patrol secure init` (compose service secure-init); deploy/wheels downloads the same
RUN if ls wheels/*.whl >/dev/null 2>&1; then \
        echo "installing offline from wheels/" && pip install --no-index --find-links wheels ".[live,secure]" ; \
    else \
        echo "wheels/ is empty: installing from the package index" && pip install ".[live,secure]" ; \
    fi \
    && rm -rf wheels \
    && python -c "import zenoh, msgspec, numpy, mcap, foxglove, cryptography, onboard, planner, sim, recorder, live, patrol.runtime.router"

WORKDIR /data
# compose.yaml gives each service its command in exec form and `init: true`, so a
# SIGTERM from `docker compose stop` reaches the Python process, which closes its
# Zenoh session (and the recorder its MCAP log) before the grace period ends.
CMD ["patrol", "--help"]
