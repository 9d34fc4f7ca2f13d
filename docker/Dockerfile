# One image for both roles of the deployed topology (see compose.yaml):
#   docker run -e PDG_MAVLINK_KEY IMAGE service --zenoh-config /etc/pdg/zenoh-guidance.json5
#   docker run -e PDG_MAVLINK_KEY IMAGE vehicle --case 2 --zenoh-config ... --out /out
# MAVLink 2 signing is on, so both need the same key, never baked into the image: the
# environment (as above, from `pdg keygen FILE`), or a mounted file of uid 10001, mode 0600:
#   docker run -v "$PWD/mavlink.key:/run/secrets/mavlink.key:ro" IMAGE service \
#     --key-file /run/secrets/mavlink.key ...
# Build from the repository root (the context must hold pyproject.toml):
#   docker build -f docker/Dockerfile -t pdg .
# docker/Dockerfile.dockerignore keeps the local venv, caches and outputs out of the context.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
# Only what the package needs: metadata first, then its packages (the lab included, so that
# `pdg lab ...` runs in the image too).
COPY pyproject.toml README.md ./
COPY pdg_errors ./pdg_errors
COPY pdg ./pdg
COPY lab ./lab
COPY protocol ./protocol
COPY service ./service
COPY sim_vehicle ./sim_vehicle
RUN pip install . \
    && rm -rf /src/build /src/*.egg-info

# Run unprivileged; /out is where `pdg vehicle --out /out` writes its summaries and tlogs.
RUN useradd --create-home --uid 10001 pdg \
    && mkdir -p /out /etc/pdg \
    && chown pdg:pdg /out
USER pdg
WORKDIR /home/pdg
VOLUME ["/out"]

ENTRYPOINT ["pdg"]
CMD ["--help"]
