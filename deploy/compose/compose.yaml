# FuzzyLight multi-node test topology on the embedded City1 scenario (2 x 2 intersections):
# sim-world (zenoh router, signals, detector source), channel-sim, and one sensor-node and one
# controller-node container per intersection, on a private network with no way out.
#
#   deploy/compose/build-images.sh      # once per build: the image fuzzylight-edge:local
#   docker-compose -f deploy/compose/compose.yaml up --abort-on-container-exit --exit-code-from world
#                                       # one episode; the world prints its report and exits
#   docker-compose -f deploy/compose/compose.yaml down
#
# Every link is zenoh over TLS with mutual authentication, and the world's router lets each node
# publish only its own keys; every message about an intersection (handshake, detections, y,
# features, status, commands) is sealed with that intersection's pre-shared key. Make the
# secrets once, before the first `up`:
#
#   deploy/compose/provision.sh         # into deploy/compose/secrets (or FL_SECRETS)
#
# Each container gets only its own: the CA certificate, its certificate and key (as
# /run/secrets/tls/node.pem, node.key) and its intersection's key (the world and the channel
# get every intersection's key). The files must be readable by the containers' user:
# provision.sh gives them to 10001 (the image's user) when run as root; otherwise set
# FL_UID/FL_GID to the owner of the files.
#
# Per run (environment of docker-compose): FL_STEPS (3600), FL_MIN_STEP_MS (0: as fast as the
# answers come; e.g. 20 to pace a run so faults land mid-episode), FL_IMAGE, FL_SECRETS.
# deploy/compose/test.sh builds, provisions, runs, breaks and heals it.

x-node: &node
  image: ${FL_IMAGE:-fuzzylight-edge:local}
  user: "${FL_UID:-10001}:${FL_GID:-10001}"
  networks: [fuzzylight]
  # iceoryx2 keeps detector frames in /dev/shm; Docker's default of 64 MB is too tight for a
  # host that runs a detector source beside its sensor (source = "iceoryx2"). Here detections
  # come over zenoh from the world's container, but the size is set as a deployment would.
  shm_size: 256m
  read_only: true
  tmpfs:
    - /tmp
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  restart: "no"
  stop_grace_period: 5s

x-health: &health
  interval: 2s
  timeout: 3s
  retries: 3
  start_period: 120s

services:
  world:
    <<: *node
    volumes:
      - ./config:/etc/fuzzylight:ro
      - ${FL_SECRETS:-./secrets}/tls/ca.pem:/run/secrets/tls/ca.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/world.pem:/run/secrets/tls/node.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/world.key:/run/secrets/tls/node.key:ro
      - ${FL_SECRETS:-./secrets}/keys:/run/secrets/keys:ro
    entrypoint: ["/usr/local/bin/sim-world"]
    environment:
      FUZZYLIGHT_WORLD_CONFIG: /etc/fuzzylight/sim-world.toml
      FUZZYLIGHT_WORLD__STEPS: ${FL_STEPS:-3600}
      FUZZYLIGHT_WORLD__LOCKSTEP__MIN_STEP_MS: ${FL_MIN_STEP_MS:-0}
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/sim-world", "--healthcheck"]

  channel:
    <<: *node
    volumes:
      - ./config:/etc/fuzzylight:ro
      - ${FL_SECRETS:-./secrets}/tls/ca.pem:/run/secrets/tls/ca.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/channel-0.pem:/run/secrets/tls/node.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/channel-0.key:/run/secrets/tls/node.key:ro
      - ${FL_SECRETS:-./secrets}/keys:/run/secrets/keys:ro
    entrypoint: ["/usr/local/bin/channel-sim"]
    environment:
      FUZZYLIGHT_CHANNEL_CONFIG: /etc/fuzzylight/channel-sim.toml
    depends_on:
      world: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/channel-sim", "--healthcheck"]

  controller-0:
    <<: *node
    volumes:
      - ./config:/etc/fuzzylight:ro
      - ${FL_SECRETS:-./secrets}/tls/ca.pem:/run/secrets/tls/ca.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/controller-0.pem:/run/secrets/tls/node.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/controller-0.key:/run/secrets/tls/node.key:ro
      - ${FL_SECRETS:-./secrets}/keys/0.key:/run/secrets/keys/0.key:ro
    entrypoint: ["/usr/local/bin/controller-node"]
    environment:
      FUZZYLIGHT_CONTROLLER_CONFIG: /etc/fuzzylight/controller-node.toml
      FUZZYLIGHT_CONTROLLER__INTERSECTIONS: "[0]"
    depends_on:
      world: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/controller-node", "--healthcheck"]

  sensor-0:
    <<: *node
    volumes:
      - ./config:/etc/fuzzylight:ro
      - ${FL_SECRETS:-./secrets}/tls/ca.pem:/run/secrets/tls/ca.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/sensor-0.pem:/run/secrets/tls/node.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/sensor-0.key:/run/secrets/tls/node.key:ro
      - ${FL_SECRETS:-./secrets}/keys/0.key:/run/secrets/keys/0.key:ro
    entrypoint: ["/usr/local/bin/sensor-node"]
    environment:
      FUZZYLIGHT_SENSOR_CONFIG: /etc/fuzzylight/sensor-node.toml
      FUZZYLIGHT_SENSOR__INTERSECTIONS: "[0]"
    depends_on:
      world: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/sensor-node", "--healthcheck"]

  controller-1:
    <<: *node
    volumes:
      - ./config:/etc/fuzzylight:ro
      - ${FL_SECRETS:-./secrets}/tls/ca.pem:/run/secrets/tls/ca.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/controller-1.pem:/run/secrets/tls/node.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/controller-1.key:/run/secrets/tls/node.key:ro
      - ${FL_SECRETS:-./secrets}/keys/1.key:/run/secrets/keys/1.key:ro
    entrypoint: ["/usr/local/bin/controller-node"]
    environment:
      FUZZYLIGHT_CONTROLLER_CONFIG: /etc/fuzzylight/controller-node.toml
      FUZZYLIGHT_CONTROLLER__INTERSECTIONS: "[1]"
    depends_on:
      world: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/controller-node", "--healthcheck"]

  sensor-1:
    <<: *node
    volumes:
      - ./config:/etc/fuzzylight:ro
      - ${FL_SECRETS:-./secrets}/tls/ca.pem:/run/secrets/tls/ca.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/sensor-1.pem:/run/secrets/tls/node.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/sensor-1.key:/run/secrets/tls/node.key:ro
      - ${FL_SECRETS:-./secrets}/keys/1.key:/run/secrets/keys/1.key:ro
    entrypoint: ["/usr/local/bin/sensor-node"]
    environment:
      FUZZYLIGHT_SENSOR_CONFIG: /etc/fuzzylight/sensor-node.toml
      FUZZYLIGHT_SENSOR__INTERSECTIONS: "[1]"
    depends_on:
      world: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/sensor-node", "--healthcheck"]

  controller-2:
    <<: *node
    volumes:
      - ./config:/etc/fuzzylight:ro
      - ${FL_SECRETS:-./secrets}/tls/ca.pem:/run/secrets/tls/ca.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/controller-2.pem:/run/secrets/tls/node.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/controller-2.key:/run/secrets/tls/node.key:ro
      - ${FL_SECRETS:-./secrets}/keys/2.key:/run/secrets/keys/2.key:ro
    entrypoint: ["/usr/local/bin/controller-node"]
    environment:
      FUZZYLIGHT_CONTROLLER_CONFIG: /etc/fuzzylight/controller-node.toml
      FUZZYLIGHT_CONTROLLER__INTERSECTIONS: "[2]"
    depends_on:
      world: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/controller-node", "--healthcheck"]

  sensor-2:
    <<: *node
    volumes:
      - ./config:/etc/fuzzylight:ro
      - ${FL_SECRETS:-./secrets}/tls/ca.pem:/run/secrets/tls/ca.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/sensor-2.pem:/run/secrets/tls/node.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/sensor-2.key:/run/secrets/tls/node.key:ro
      - ${FL_SECRETS:-./secrets}/keys/2.key:/run/secrets/keys/2.key:ro
    entrypoint: ["/usr/local/bin/sensor-node"]
    environment:
      FUZZYLIGHT_SENSOR_CONFIG: /etc/fuzzylight/sensor-node.toml
      FUZZYLIGHT_SENSOR__INTERSECTIONS: "[2]"
    depends_on:
      world: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/sensor-node", "--healthcheck"]

  controller-3:
    <<: *node
    volumes:
      - ./config:/etc/fuzzylight:ro
      - ${FL_SECRETS:-./secrets}/tls/ca.pem:/run/secrets/tls/ca.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/controller-3.pem:/run/secrets/tls/node.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/controller-3.key:/run/secrets/tls/node.key:ro
      - ${FL_SECRETS:-./secrets}/keys/3.key:/run/secrets/keys/3.key:ro
    entrypoint: ["/usr/local/bin/controller-node"]
    environment:
      FUZZYLIGHT_CONTROLLER_CONFIG: /etc/fuzzylight/controller-node.toml
      FUZZYLIGHT_CONTROLLER__INTERSECTIONS: "[3]"
    depends_on:
      world: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/controller-node", "--healthcheck"]

  sensor-3:
    <<: *node
    volumes:
      - ./config:/etc/fuzzylight:ro
      - ${FL_SECRETS:-./secrets}/tls/ca.pem:/run/secrets/tls/ca.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/sensor-3.pem:/run/secrets/tls/node.pem:ro
      - ${FL_SECRETS:-./secrets}/tls/sensor-3.key:/run/secrets/tls/node.key:ro
      - ${FL_SECRETS:-./secrets}/keys/3.key:/run/secrets/keys/3.key:ro
    entrypoint: ["/usr/local/bin/sensor-node"]
    environment:
      FUZZYLIGHT_SENSOR_CONFIG: /etc/fuzzylight/sensor-node.toml
      FUZZYLIGHT_SENSOR__INTERSECTIONS: "[3]"
    depends_on:
      world: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/sensor-node", "--healthcheck"]

networks:
  fuzzylight:
    # Private: the containers reach each other and nothing else.
    internal: true
