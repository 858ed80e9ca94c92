# Variant: the official Zenoh router image (zenohd) in place of `swarm router`, for users
# who can pull from Docker Hub. Merge it over the main file:
#
#   docker-compose -f deploy/docker-compose.yml -f deploy/docker-compose.zenohd.yml up --scale agent=4
#
# ZENOH_IMAGE should carry the version of the eclipse-zenoh Python package in the swarm
# image (`docker run --rm swarm-formation pip show eclipse-zenoh`), 1.10.x here. The image
# runs /zenohd with these arguments; multicast scouting off and explicit endpoints, as every
# node of a run. Not tested here: no registry can be reached from the machine the tests run
# on (tests/system/test_deploy_docker.py only checks that the merged file is valid).
version: "3.8"

services:
  router:
    image: ${ZENOH_IMAGE:-eclipse/zenoh:1.10.2}
    command:
      - --listen=tcp/0.0.0.0:7447
      - --no-multicast-scouting
      - --cfg=scouting/gossip/enabled:false
      - --cfg=transport/shared_memory/enabled:false
      - --rest-http-port=8000
    environment:
      RUST_LOG: info
    # The image has no Python; its REST plugin answers for the router's admin space.
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/local/router"]
