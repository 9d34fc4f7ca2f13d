# The deployed topology: a zenoh router, the guidance service and the SITL vehicles as zenoh
# clients of it. Run from the repository root:
#   docker compose -f docker/compose.yaml up --build --exit-code-from vehicles
# Vehicle summaries (<name>.json), tlogs and trajectories land in the vehicle-out volume
# (owned by the image's unprivileged user); copy them out with
#   docker compose -f docker/compose.yaml cp vehicles:/out docker/out
# tests/docker/test_compose.py validates this file with docker-compose and runs the same
# commands as plain processes; keep each `command` a one-line flow list (the test reads it).

x-pdg: &pdg
  image: pdg:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment:
    # MAVLink 2 signing is on: both sides take the same hex key from the host's environment
    # (never from this file). Make one with `pdg keygen FILE`, then
    # `export PDG_MAVLINK_KEY=$(cat FILE)`; compose refuses to start without it.
    PDG_MAVLINK_KEY: ${PDG_MAVLINK_KEY:?set PDG_MAVLINK_KEY to a key from pdg keygen FILE}

services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    init: true
    restart: unless-stopped
    command: ["-c", "/etc/zenoh/router.json5"]
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    volumes:
      - ./zenoh/router.json5:/etc/zenoh/router.json5:ro
      - ./zenoh/users.txt:/etc/zenoh/users.txt:ro
    ports:
      - "7447:7447"

  guidance:
    <<: *pdg
    init: true
    restart: on-failure
    command: ["service", "--zenoh-config", "/etc/pdg/zenoh-guidance.json5"]
    volumes:
      - ./zenoh/guidance.json5:/etc/pdg/zenoh-guidance.json5:ro
    depends_on:
      - router

  vehicles:
    <<: *pdg
    init: true
    command: ["vehicle", "--case", "2", "--zenoh-config", "/etc/pdg/zenoh-vehicle.json5", "--out", "/out"]
    volumes:
      - ./zenoh/vehicle.json5:/etc/pdg/zenoh-vehicle.json5:ro
      - vehicle-out:/out
    depends_on:
      - router
      - guidance

volumes:
  vehicle-out:
