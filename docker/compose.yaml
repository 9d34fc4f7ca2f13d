# The deployed topology: a zenoh router, the guidance service and the SITL vehicles as zenoh
# clients of it, each vehicle with its own signing key, system id and zenoh login. Set up once,
# from the repository root (docker/README.md says why the chown):
#   pdg credentials --out docker/credentials --case 2
#   sudo chown -R 10001:10001 docker/credentials
# then run:
#   docker compose -f docker/compose.yaml up --build --exit-code-from vehicles
# The credentials are compose secrets, which docker bind-mounts and never creates: without
# docker/credentials no container starts ("bind source path does not exist").
# Vehicle summaries (<name>.json), tlogs and trajectories land in the vehicle-out volume
# (owned by the image's unprivileged user); copy them out with
#   docker compose -f docker/compose.yaml cp vehicles:/out docker/out
# tests/docker/test_compose.py validates this file with docker-compose and runs the same
# commands as plain processes; keep each `command` a one-line flow list, each service's secret
# a one-line JSON object and each secret's `file` on its own line (the test reads them).

x-pdg: &pdg
  image: pdg:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile

services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    init: true
    restart: unless-stopped
    command: ["-c", "/etc/zenoh/router.json5"]
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    secrets:
      - {"source": "router-config", "target": "/etc/zenoh/router.json5"}
      - {"source": "router-users", "target": "/etc/zenoh/users.txt"}
    ports:
      - "7447:7447"

  guidance:
    <<: *pdg
    init: true
    restart: on-failure
    command: ["service", "--zenoh-config", "/etc/pdg/zenoh-guidance.json5", "--keystore", "/run/secrets/guidance"]
    volumes:
      - ./zenoh/guidance.json5:/etc/pdg/zenoh-guidance.json5:ro
    secrets:
      - {"source": "guidance-credentials", "target": "/run/secrets/guidance"}
    depends_on:
      - router

  vehicles:
    <<: *pdg
    init: true
    command: ["vehicle", "--case", "2", "--zenoh-config", "/etc/pdg/zenoh-vehicle.json5", "--credentials", "/run/secrets/vehicles", "--out", "/out"]
    volumes:
      - ./zenoh/vehicle.json5:/etc/pdg/zenoh-vehicle.json5:ro
      - vehicle-out:/out
    secrets:
      - {"source": "vehicle-credentials", "target": "/run/secrets/vehicles"}
    depends_on:
      - router
      - guidance

volumes:
  vehicle-out:

# What `pdg credentials --out docker/credentials` writes; each service gets only its own part.
secrets:
  router-config:
    file: ./credentials/router/router.json5
  router-users:
    file: ./credentials/router/users.txt
  guidance-credentials:
    file: ./credentials/guidance
  vehicle-credentials:
    file: ./credentials/vehicles
