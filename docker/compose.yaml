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
# The flight logger writes a ULog (and its .mcap) per flight into the project's volume `data`,
# where the bridge serves them to QGroundControl's Log Download and the autopilot keeps its
# parameters, mission, fence and rally points (`down -v` forgets them).
# The live view (docs/view.md), a profile: Foxglove at ws://127.0.0.1:${VIEW_PORT:-8765}
#   docker compose -f docker/compose.yaml --profile view up
# Environment (all optional): VEHICLE_ID (0), SENSORS (indoor, as tricopter-sitl: what the autopilot
# flies on, through the estimator; truth, outdoor), GCS_HOST, API_HOST, HOST_GATEWAY (host-gateway; an IP
# for engines without it, e.g. podman 4), SIM_SPEED (1 = real time), LOG_LEVEL (INFO),
# SITL_IMAGE (tricopter-sitl:latest), VIEW_PORT (8765: the host port of the view; one per vehicle),
# VIEW_BIND (127.0.0.1: the host address it is published on; 0.0.0.0 for other machines).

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

x-data: &data
  - data:/var/lib/tricopter-sitl   # the image's TRICOPTER_SITL_DATA_DIR

services:
  autopilot:
    <<: *sitl
    command: ["tricopter-autopilot", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--sensors", "${SENSORS:-indoor}",
              "--zenoh-listen", "tcp/0.0.0.0:7450"]
    volumes: *data

  plant:
    <<: *sitl
    command: ["tricopter-plant", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--sensors", "${SENSORS:-indoor}",
              "--speed", "${SIM_SPEED:-1}", "--zenoh-connect", "tcp/autopilot:7450"]
    depends_on: [autopilot]

  bridge:
    <<: *sitl
    command: ["tricopter-bridge", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--gcs-host", "${GCS_HOST:-host.docker.internal}", "--api-host", "${API_HOST:-host.docker.internal}",
              "--zenoh-connect", "tcp/autopilot:7450", "--heartbeat-mirror", "127.0.0.1:14599"]
    depends_on: [autopilot]
    volumes: *data
    extra_hosts:
      - "host.docker.internal:${HOST_GATEWAY:-host-gateway}"

  logger:
    <<: *sitl
    command: ["tricopter-logger", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--zenoh-connect", "tcp/autopilot:7450"]
    depends_on: [autopilot]
    volumes: *data

  view:
    <<: *sitl
    profiles: [view]
    command: ["tricopter-view", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--view-host", "0.0.0.0", "--zenoh-connect", "tcp/autopilot:7450"]
    depends_on: [autopilot]
    ports:
      - "${VIEW_BIND:-127.0.0.1}:${VIEW_PORT:-8765}:8765"

volumes:
  data:
