#!/bin/sh
# The image's entrypoint: one image, every role. The first argument names the role; the
# environment configures it (deploy/README.md), and further arguments pass through as flags.
#
#   router | world | coordinator | agent | record   the nodes (docs/protocol.md)
#   anything else                                      swarm ARGS (healthcheck, simulate, compare...)
set -eu
# A node waits for its router (SWARM_CONNECT) to accept a session, up to the start timeout,
# so the start order of containers does not matter.
wait_for_router() {
  swarm healthcheck router --quiet --timeout "${SWARM_START_TIMEOUT:-60}" || exit 1
}
role="${1:-}"
[ $# -gt 0 ] && shift
case "$role" in
  router)
    exec swarm router "$@"
    ;;
  world)
    # SWARM_LATENCY holds one or more CHANNEL=SPEC words, each a --latency flag.
    for spec in ${SWARM_LATENCY:-}; do set -- "$@" --latency "$spec"; done
    # SWARM_SET holds one or more SECTION.KEY=VALUE words, each a --set flag.
    for value in ${SWARM_SET:-}; do set -- "$@" --set "$value"; done
    [ -n "${SWARM_DURATION:-}" ] && set -- "$@" --duration "$SWARM_DURATION"
    [ -n "${SWARM_ROBOTS:-}" ] && set -- "$@" --robots "$SWARM_ROBOTS"
    [ -n "${SWARM_SEED:-}" ] && set -- "$@" --seed "$SWARM_SEED"
    [ -n "${SWARM_SPEED:-}" ] && set -- "$@" --speed "$SWARM_SPEED"
    [ -n "${SWARM_START_TIMEOUT:-}" ] && set -- "$@" --start-timeout "$SWARM_START_TIMEOUT"
    wait_for_router
    exec swarm world "${SWARM_SCENARIO:-paper-fig5}" --mode "${SWARM_MODE:-lockstep}" "$@"
    ;;
  coordinator | agent)
    [ -n "${SWARM_START_TIMEOUT:-}" ] && set -- "$@" --start-timeout "$SWARM_START_TIMEOUT"
    wait_for_router
    exec swarm "$role" "$@"
    ;;
  record)
    [ -n "${SWARM_START_TIMEOUT:-}" ] && set -- "$@" --start-timeout "$SWARM_START_TIMEOUT"
    wait_for_router
    trace="${SWARM_TRACE:-/traces/${SWARM_RUN:-run}.mcap}"
    # A trace already there is this run's earlier part: Docker restarted this recorder (the
    # same container under Compose, a new task in a stack) and the first file must stay. The
    # next free <stem>.part<K>.mcap is this one's, as `swarm run` names a restart's part.
    if [ -e "$trace" ]; then
      stem="${trace%.mcap}"
      part=2
      while [ -e "$stem.part$part.mcap" ]; do part=$((part + 1)); done
      trace="$stem.part$part.mcap"
      set -- "$@" --part "$part"
    fi
    exec swarm record -o "$trace" "$@"
    ;;
  "" | -h | --help)
    exec swarm --help
    ;;
  *)
    exec swarm "$role" "$@"
    ;;
esac
