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

# Dependencies first, so a change to the sources rebuilds only the last layers: exactly the
# lock's runtime part (deploy/requirements.txt, made by scripts/lock.sh), hash-checked.
COPY deploy/wheels/ /tmp/wheels/
COPY deploy/requirements.txt pyproject.toml /src/
RUN python3 -m venv /opt/swarm \
 && if ls /tmp/wheels/*.whl >/dev/null 2>&1; then set -- --no-index --find-links /tmp/wheels; fi \
 && /opt/swarm/bin/pip install --quiet "$@" --require-hashes -r /src/requirements.txt \
 && /opt/swarm/bin/python -c 'import matplotlib.pyplot, zenoh'

COPY README.md /src/
COPY swarm/ /src/swarm/
COPY agent/ /src/agent/
COPY world/ /src/world/
COPY coordinator/ /src/coordinator/
# The project itself, built by the setuptools that pyproject.toml's [tool.uv] pins (installed
# for the build, then removed: the image holds the lock's packages and the project only).
RUN if ls /tmp/wheels/*.whl >/dev/null 2>&1; then set -- --no-index --find-links /tmp/wheels; fi \
 && setuptools="$(python3 -c 'import tomllib; print(tomllib.load(open("/src/pyproject.toml", "rb"))["tool"]["uv"]["build-constraint-dependencies"][0])')" \
 && /opt/swarm/bin/pip install --quiet "$@" "$setuptools" \
 && /opt/swarm/bin/pip install --quiet "$@" --no-deps --no-build-isolation /src \
 && /opt/swarm/bin/pip uninstall --quiet --yes setuptools \
 && rm -rf /src \
 && swarm --help >/dev/null

COPY deploy/entrypoint.sh /usr/local/bin/swarm-entrypoint
WORKDIR /traces
ENTRYPOINT ["swarm-entrypoint"]
CMD ["--help"]
