# One vehicle of the tricopter SITL: its autopilot (the vehicle's Zenoh router), plant and
# MAVLink bridge, each in its own container of the same image (docker/Dockerfile).
#
#   docker compose -f docker/compose.yaml up --build          # vehicle 0
#   VEHICLE_ID=1 docker compose -f docker/compose.yaml -p tricopter-sitl-1 up -d   # vehicle 1, next to it
#
# The bridge sends MAVLink to the machine running the ground station and the API client:
#   GCS link -> ${GCS_HOST}:14550, API link -> ${API_HOST}:14540+N; it answers from wherever they reply.
# Default host.docker.internal: Docker Desktop defines it; on a Linux engine the extra_hosts entry
# below maps it to the host (host-gateway). Linux host networking instead: compose.host.yaml.
# Environment (all optional): VEHICLE_ID (0), GCS_HOST, API_HOST, HOST_GATEWAY (host-gateway; an IP
# for engines without it, e.g. podman 4), SIM_SPEED (1 = real time), LOG_LEVEL (INFO),
# SITL_IMAGE (tricopter-sitl:latest).

name: tricopter-sitl

x-sitl: &sitl
  image: ${SITL_IMAGE:-tricopter-sitl:latest}
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true                 # Python as PID 1 would ignore SIGTERM
  stop_grace_period: 5s
  environment:
    NUMBA_DEBUG_CACHE: ${NUMBA_DEBUG_CACHE:-0}

services:
  autopilot:
    <<: *sitl
    command: ["tricopter-autopilot", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--zenoh-listen", "tcp/0.0.0.0:7450"]

  plant:
    <<: *sitl
    command: ["tricopter-plant", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--speed", "${SIM_SPEED:-1}", "--zenoh-connect", "tcp/autopilot:7450"]
    depends_on: [autopilot]

  bridge:
    <<: *sitl
    command: ["tricopter-bridge", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--gcs-host", "${GCS_HOST:-host.docker.internal}", "--api-host", "${API_HOST:-host.docker.internal}",
              "--zenoh-connect", "tcp/autopilot:7450", "--heartbeat-mirror", "127.0.0.1:14599"]
    depends_on: [autopilot]
    extra_hosts:
      - "host.docker.internal:${HOST_GATEWAY:-host-gateway}"
