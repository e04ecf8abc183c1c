# One image for every Python service of compose.yaml (sim, planner, onboard, recorder, live).
#   docker build -t patrol .      (compose.yaml builds it for you: `docker compose up`)
# The Zenoh router is not in this image: compose.yaml runs the official eclipse/zenoh image.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
# Only what `pip install .` needs (see .dockerignore); one COPY per package of pyproject.toml.
COPY pyproject.toml README.md ./
COPY patrol ./patrol
COPY onboard ./onboard
COPY planner ./planner
COPY sim ./sim
COPY recorder ./recorder
COPY live ./live
# the live extra: the Foxglove bridge (compose service live)
RUN pip install .[live] && python -c "import zenoh, msgspec, numpy, mcap, foxglove, onboard, planner, sim, recorder, live"

WORKDIR /data
# compose.yaml gives each service its command in exec form and `init: true`, so a
# SIGTERM from `docker compose stop` reaches the Python process, which closes its
# Zenoh session (and the recorder its MCAP log) before the grace period ends.
CMD ["patrol", "--help"]
