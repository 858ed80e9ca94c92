#!/usr/bin/env bash
# Make this machine ready for the Docker tests, with no image registry in reach:
#   1. the Docker packages (Debian's docker.io and docker-compose), if missing;
#   2. a Docker engine (dockerd --iptables=false), if none answers;
#   3. a base image made with debootstrap and `docker import` (kept: skipped when it exists);
#   4. the wheels of the locked dependencies (deploy/requirements.txt) in deploy/wheels/ (kept:
#      skipped when present);
#   5. the image, built from deploy/Dockerfile on that base.
# Prints the built image's tag as its last line. Needs root for steps 1-3 when they are due.
#
#   deploy/ci-docker.sh [TAG]        (default swarm-formation:latest)
#
# Environment: SWARM_BASE_IMAGE (default swarm-formation-base:bookworm), DOCKERD_LOG.
set -euo pipefail
cd "$(dirname "$0")/.."

TAG="${1:-swarm-formation:latest}"
BASE="${SWARM_BASE_IMAGE:-swarm-formation-base:bookworm}"
DOCKERD_LOG="${DOCKERD_LOG:-/var/log/swarm-dockerd.log}"
PY="${PYTHON:-python3}"
say() { echo "ci-docker: $*" >&2; }
die() { echo "ci-docker: FAILED: $*" >&2; exit 1; }

# One caller at a time, for every step: steps 1-3 change the machine (other checkouts may run
# them too), and CI starts this script in the background while the Docker tests' fixture
# calls it again, which then waits here for the first and finds everything in place.
lock=/var/lock/swarm-ci-docker.lock
[ -w /var/lock ] || lock=/tmp/swarm-ci-docker.lock
exec 9>"$lock"
flock 9

if ! command -v dockerd >/dev/null || ! command -v docker-compose >/dev/null \
  || ! command -v debootstrap >/dev/null || ! command -v docker >/dev/null; then
  [ "$(id -u)" = 0 ] || die "docker.io, docker-compose and debootstrap are missing and I am not root"
  say "installing docker.io docker-compose debootstrap"
  apt-get update -qq || die "apt-get update failed"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq docker.io docker-compose debootstrap \
    >/tmp/swarm-ci-docker-apt.log 2>&1 || { tail -20 /tmp/swarm-ci-docker-apt.log >&2; die "apt-get install failed"; }
fi

if ! docker info >/dev/null 2>&1; then
  [ "$(id -u)" = 0 ] || die "no Docker engine answers and I am not root to start one"
  say "starting dockerd --iptables=false (log: $DOCKERD_LOG)"
  # setsid: the engine outlives this script and the test session that called it. 9>&-: it
  # must not inherit the lock's descriptor, or it holds the lock for its whole life and the
  # next caller (the Docker tests' fixture, after CI's background call) waits forever.
  setsid nohup dockerd --iptables=false >"$DOCKERD_LOG" 2>&1 </dev/null 9>&- &
  for _ in $(seq 1 120); do
    docker info >/dev/null 2>&1 && break
    sleep 0.5
  done
  docker info >/dev/null 2>&1 || { tail -20 "$DOCKERD_LOG" >&2; die "dockerd did not come up in 60 s"; }
fi

if ! docker image inspect "$BASE" >/dev/null 2>&1; then
  say "making base image $BASE with debootstrap (about 80 s)"
  root="$(mktemp -d /tmp/swarm-base.XXXXXX)"
  trap 'rm -rf "$root"' EXIT
  debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
    bookworm "$root" >/tmp/swarm-ci-docker-debootstrap.log 2>&1 \
    || { tail -20 /tmp/swarm-ci-docker-debootstrap.log >&2; die "debootstrap failed"; }
  rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
  tar -C "$root" -c . | docker import - "$BASE" >/dev/null || die "docker import failed"
  rm -rf "$root"
  trap - EXIT
fi

# The dependencies' wheels for the image's Python (bookworm's 3.11, like this host's): the
# lock's runtime part (deploy/requirements.txt, hash-checked) and the pinned setuptools that
# builds the project itself offline. A stamp names what was downloaded.
setuptools="$("$PY" - <<'PY'
import tomllib
with open("pyproject.toml", "rb") as f:
    print(tomllib.load(f)["tool"]["uv"]["build-constraint-dependencies"][0])
PY
)"
stamp="$(sha256sum deploy/requirements.txt | cut -d' ' -f1) $setuptools"
if [ "$(cat deploy/wheels/.stamp 2>/dev/null)" != "$stamp" ]; then
  say "downloading wheels into deploy/wheels/"
  rm -f deploy/wheels/*.whl
  "$PY" -m pip download --quiet --only-binary=:all: --require-hashes --dest deploy/wheels \
    -r deploy/requirements.txt || die "pip download of the locked dependencies failed"
  "$PY" -m pip download --quiet --only-binary=:all: --no-deps --dest deploy/wheels "$setuptools" \
    || die "pip download of $setuptools failed"
  echo "$stamp" >deploy/wheels/.stamp
fi

say "building $TAG on $BASE"
DOCKER_BUILDKIT=0 docker build --quiet --build-arg "BASE_IMAGE=$BASE" -f deploy/Dockerfile \
  -t "$TAG" . >/dev/null || die "docker build failed"
echo "$TAG"
