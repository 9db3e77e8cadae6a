# One vehicle with Linux host networking: the containers share the host's network, so the
# processes use their native defaults, exactly as `tricopter-sitl` does: the autopilot is the
# Zenoh router on tcp/127.0.0.1:7450+N, the bridge sends to 127.0.0.1:14550 (GCS) and
# 127.0.0.1:14540+N (API) and listens on 18570+N / 14580+N. Linux engines only (Docker Desktop's
# "host" is its VM).
#
#   docker compose -f docker/compose.host.yaml up --build
#   VEHICLE_ID=1 HEALTH_PORT=14600 docker compose -f docker/compose.host.yaml -p tricopter-sitl-host-1 up -d
#
# The flight logger and the data volume as in compose.yaml; the live view, a profile, on the host's
# 127.0.0.1:${VIEW_PORT:-8765} (`--profile view`).
# Environment (all optional): VEHICLE_ID (0), SENSORS (indoor, as tricopter-sitl: what the autopilot
# flies on, through the estimator; truth, outdoor), GCS_HOST / API_HOST (127.0.0.1; another address
# makes the bridge listen on all interfaces), SIM_SPEED (1), LOG_LEVEL, SITL_IMAGE, HEALTH_PORT
# (14599: the loopback port of the bridge's health-check HEARTBEAT copy; one per vehicle here,
# since the vehicles share the host's network), VIEW_PORT (8765; one per vehicle here too),
# VIEW_BIND (127.0.0.1).
name: tricopter-sitl-host

x-sitl: &sitl
  image: ${SITL_IMAGE:-tricopter-sitl:latest}
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true
  network_mode: host
  stop_grace_period: 5s
  environment:
    NUMBA_DEBUG_CACHE: ${NUMBA_DEBUG_CACHE:-0}

x-data: &data
  - data:/var/lib/tricopter-sitl   # the image's TRICOPTER_SITL_DATA_DIR

services:
  autopilot:
    <<: *sitl
    command: ["tricopter-autopilot", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--sensors", "${SENSORS:-indoor}"]
    volumes: *data

  plant:
    <<: *sitl
    command: ["tricopter-plant", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--sensors", "${SENSORS:-indoor}",
              "--speed", "${SIM_SPEED:-1}"]
    depends_on: [autopilot]

  bridge:
    <<: *sitl
    command: ["tricopter-bridge", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--gcs-host", "${GCS_HOST:-127.0.0.1}", "--api-host", "${API_HOST:-127.0.0.1}",
              "--heartbeat-mirror", "127.0.0.1:${HEALTH_PORT:-14599}"]
    depends_on: [autopilot]
    volumes: *data

  logger:
    <<: *sitl
    command: ["tricopter-logger", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}"]
    depends_on: [autopilot]
    volumes: *data

  view:
    <<: *sitl
    profiles: [view]
    command: ["tricopter-view", "--vehicle-id", "${VEHICLE_ID:-0}", "--log-level", "${LOG_LEVEL:-INFO}",
              "--view-host", "${VIEW_BIND:-127.0.0.1}", "--view-port", "${VIEW_PORT:-8765}"]
    depends_on: [autopilot]

volumes:
  data:
