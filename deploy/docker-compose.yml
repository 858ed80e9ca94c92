# A whole run in containers: one router, the world, the coordinator, the recorder and N
# identical agents that claim their robot slots from the world. deploy/README.md explains it.
#
#   docker-compose -f deploy/docker-compose.yml up --scale agent=4     (Compose)
#   docker stack deploy -c deploy/docker-compose.yml swarm             (Docker Swarm)
#
# Everything is set from the environment (or an .env file next to this one):
#   SWARM_SCENARIO  paper-fig5      built-in scenario name, or a TOML path inside the container
#   SWARM_RUN       demo            run id: the key namespace, and the trace's name
#   SWARM_ROBOTS    (scenario's)    --robots for the world; also the stack's agent replicas
#   SWARM_MODE      lockstep        lockstep | realtime
#   SWARM_SPEED     (1)             realtime: sim seconds per wall second
#   SWARM_LATENCY   (none)          channel model, CHANNEL=SPEC words, e.g. "state=5ticks rk=2ticks"
#   SWARM_SET       (none)          scenario overrides, SECTION.KEY=VALUE words (swarm run --set)
#   SWARM_SEED      (scenario's)    seed of the channel model
#   SWARM_DURATION  (scenario's)    sim seconds
#   SWARM_ROUTER    tcp/router:7447 the router every node connects to
#   SWARM_ROUTER_PEERS (none)       routers on other hosts this router connects to (mesh)
#   SWARM_LOWLATENCY 0              1: Zenoh's low-latency transport, on every node
#   SWARM_START_TIMEOUT 120         seconds a node waits for the others at the start
#   SWARM_TRACES    ./traces        host directory for the trace (relative: to this file)
#   SWARM_IMAGE     swarm-formation:latest
#   SWARM_BASE_IMAGE python:3.11-slim-bookworm   base of the image built by `build`
version: "3.8"

x-node: &node
  image: ${SWARM_IMAGE:-swarm-formation:latest}
  depends_on: [router]
  # Compose; a stack uses deploy.restart_policy. A node that fails is tried again, at most
  # 3 times like `swarm run --max-restarts`: an agent or the coordinator killed mid-run
  # rejoins it from the current state, a recorder writes the next part of the trace
  # (docs/reliability.md, deploy/README.md "When a container dies"); one that ends its run
  # (status 0) is done. The world overrides this: its exit ends the run.
  restart: on-failure:3
  networks: [swarm]
  deploy: &deploy
    endpoint_mode: dnsrr # a stack's overlay with VIP answered "No route to host" here
    restart_policy: {condition: on-failure, delay: 2s, max_attempts: 3}
  stop_grace_period: 20s # SIGTERM: the world ends the run and the recorder closes the trace

x-env: &env
  SWARM_RUN: ${SWARM_RUN:-demo}
  SWARM_CONNECT: ${SWARM_ROUTER:-tcp/router:7447}
  SWARM_LOWLATENCY: ${SWARM_LOWLATENCY:-0}
  SWARM_START_TIMEOUT: ${SWARM_START_TIMEOUT:-120}

# A node is healthy once its liveliness token swarm/<run>/alive/<member> is up
# (`swarm healthcheck MEMBER`; the run id and router from SWARM_RUN and SWARM_CONNECT).
x-health: &health
  interval: 30s
  timeout: 10s
  retries: 3
  start_period: 150s

services:
  router:
    image: ${SWARM_IMAGE:-swarm-formation:latest}
    command: ["router"]
    environment:
      SWARM_LISTEN: tcp/0.0.0.0:7447
      SWARM_CONNECT: ${SWARM_ROUTER_PEERS:-}
      SWARM_LOWLATENCY: ${SWARM_LOWLATENCY:-0}
    restart: unless-stopped
    networks: [swarm]
    healthcheck:
      test: ["CMD", "swarm", "healthcheck", "--quiet", "router", "--connect", "tcp/127.0.0.1:7447"]
      interval: 10s
      timeout: 10s
      retries: 3
      start_period: 30s
    deploy:
      <<: *deploy
      restart_policy: {condition: any, delay: 2s}

  world:
    <<: *node
    # The one image of every service, built once (`docker-compose build`) from here.
    build:
      context: ..
      dockerfile: deploy/Dockerfile
      args:
        BASE_IMAGE: ${SWARM_BASE_IMAGE:-python:3.11-slim-bookworm}
    command: ["world"]
    # Never restarted: the world's exit ends the run (docs/reliability.md), and a new world
    # would start another run from tick 0 under the same run id and trace name.
    restart: "no"
    deploy:
      <<: *deploy
      restart_policy: {condition: none}
    environment:
      <<: *env
      SWARM_SCENARIO: ${SWARM_SCENARIO:-paper-fig5}
      SWARM_ROBOTS: ${SWARM_ROBOTS:-}
      SWARM_MODE: ${SWARM_MODE:-lockstep}
      SWARM_SPEED: ${SWARM_SPEED:-}
      SWARM_LATENCY: ${SWARM_LATENCY:-}
      SWARM_SET: ${SWARM_SET:-}
      SWARM_SEED: ${SWARM_SEED:-}
      SWARM_DURATION: ${SWARM_DURATION:-}
    healthcheck:
      <<: *health
      test: ["CMD", "swarm", "healthcheck", "--quiet", "world"]

  coordinator:
    <<: *node
    command: ["coordinator"]
    environment: *env
    healthcheck:
      <<: *health
      test: ["CMD", "swarm", "healthcheck", "--quiet", "coordinator"]

  recorder:
    <<: *node
    command: ["record"]
    environment:
      <<: *env
      SWARM_TRACE: /traces/${SWARM_RUN:-demo}.mcap
    volumes:
      - ${SWARM_TRACES:-./traces}:/traces
    healthcheck:
      <<: *health
      test: ["CMD", "swarm", "healthcheck", "--quiet", "recorder"]

  agent:
    <<: *node
    command: ["agent"]
    environment: *env
    # Identical replicas: no --id, each claims the lowest free slot from the world. Compose:
    # --scale agent=N; a stack: these replicas.
    deploy:
      <<: *deploy
      replicas: ${SWARM_ROBOTS:-4}
    healthcheck:
      <<: *health
      # Any agent's token: a replica's slot is claimed at run time (swarm/cli/healthcheck.py).
      test: ["CMD", "swarm", "healthcheck", "--quiet", "agent/*"]

networks:
  swarm:
    attachable: true # a stack's overlay: `docker run --network` can join it (swarm compare...)
