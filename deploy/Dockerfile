# One image for every role: `docker run IMAGE router|world|coordinator|agent|record` (and any
# other swarm subcommand). Build from the repository root:
#
#   docker build -f deploy/Dockerfile -t swarm-formation .
#
# BASE_IMAGE: any Debian-like image with python3 (>= 3.11) and its venv module. The default
# is the public Python image; without a registry, deploy/ci-docker.sh makes one with
# debootstrap and puts the dependencies' wheels in deploy/wheels/, which are then installed
# offline. With deploy/wheels/ empty, pip installs from the package index.
ARG BASE_IMAGE=python:3.11-slim-bookworm
FROM ${BASE_IMAGE}

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/swarm/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin

# Dependencies first, so a change to the sources rebuilds only the last layers.
COPY deploy/wheels/ /tmp/wheels/
COPY pyproject.toml /src/
RUN python3 -m venv /opt/swarm \
 && if ls /tmp/wheels/*.whl >/dev/null 2>&1; then set -- --no-index --find-links /tmp/wheels; fi \
 && python3 -c 'import tomllib; print("\n".join(tomllib.load(open("/src/pyproject.toml", "rb"))["project"]["dependencies"]))' >/tmp/requirements.txt \
 && /opt/swarm/bin/pip install --quiet "$@" -r /tmp/requirements.txt \
 && /opt/swarm/bin/python -c 'import matplotlib.pyplot, zenoh'

COPY README.md /src/
COPY swarm/ /src/swarm/
COPY agent/ /src/agent/
COPY world/ /src/world/
COPY coordinator/ /src/coordinator/
RUN if ls /tmp/wheels/*.whl >/dev/null 2>&1; then set -- --no-index --find-links /tmp/wheels; fi \
 && /opt/swarm/bin/pip install --quiet "$@" /src \
 && rm -rf /src /tmp/requirements.txt \
 && swarm --help >/dev/null

COPY deploy/entrypoint.sh /usr/local/bin/swarm-entrypoint
WORKDIR /traces
ENTRYPOINT ["swarm-entrypoint"]
CMD ["--help"]
