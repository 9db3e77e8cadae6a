# syntax=docker/dockerfile:1
#
# One image for the SITL. By default it runs the whole vehicle in one container (the launcher, like
# PX4's px4-sitl images), sending MAVLink to $GCS_HOST (host.docker.internal):
#   docker run --rm -it --add-host=host.docker.internal:host-gateway tricopter-sitl
# or one process per container, the command picking the process (docker/compose.yaml):
#   tricopter-autopilot ... | tricopter-plant ... | tricopter-bridge ... | tricopter-logger ... | tricopter-view ...
# With the live view (docs/view.md) in Foxglove at ws://127.0.0.1:8765:
#   docker run --rm -it --add-host=host.docker.internal:host-gateway -e VIEW_PORT=8765 -p 127.0.0.1:8765:8765 tricopter-sitl
#
# Build from the repository root:
#   docker build -f docker/Dockerfile -t tricopter-sitl .
# Wheels come from the package index, or, when docker/wheels/ holds wheels, from there only
# (--no-index), which is how it builds with no network (docker/README.md, .ci/containers):
#   pip download --only-binary=:all: -d docker/wheels '.[view]' 'setuptools>=68' wheel
#   podman build --network=none --format docker --build-arg BASE=localhost/tricopter-base:bookworm \
#       -f docker/Dockerfile -t tricopter-sitl .
# BASE: any Debian-like image with python3 >= 3.11 and its venv module (python:3.11-slim,
# or a debootstrap'ed Debian 12 with python3-venv).
ARG BASE=python:3.11-slim

# One stage: nothing is compiled (binary wheels only, no compiler in the image), so a separate
# build stage would only add a copy of the venv. The image: the base, a venv in /opt/venv with
# the dependencies and the project, a non-root user (uid 10001) and the numba JIT cache filled.
FROM ${BASE}
LABEL org.opencontainers.image.title="tricopter-sitl" \
      org.opencontainers.image.description="SITL plant, autopilot and MAVLink bridge of the vectoring tricopter"
# NUMBA_CACHE_DIR must be writable by the user that runs the processes: numba uses a cache
# directory only if it can write there (and with none writable a process fails: "cannot cache
# function ... no locator available"). Writable by uid 10001 and by group 0 (any uid, gid 0).
# The image's own data directory (the flight logs; tricopter_common/storage.py): mount a volume
# there to keep them.
ENV PATH=/opt/venv/bin:$PATH \
    NUMBA_CACHE_DIR=/var/cache/numba \
    TRICOPTER_SITL_DATA_DIR=/var/lib/tricopter-sitl \
    GCS_HOST=host.docker.internal \
    VIEW_HOST=0.0.0.0 \
    API_HOST=host.docker.internal \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PIP_ROOT_USER_ACTION=ignore
RUN useradd --system --uid 10001 --user-group --home-dir /home/sitl --create-home --shell /usr/sbin/nologin sitl \
    && install -d -o 10001 -g 0 -m 0775 /var/cache/numba /var/lib/tricopter-sitl \
    && python3 -m venv /opt/venv
WORKDIR /src
COPY pyproject.toml ./
# The dependencies and the [view] extra (the live view and the .mcap recordings: the Foxglove SDK)
# first (this layer changes only with pyproject.toml), then trimmed in the same
# layer: the packages' own test suites (~70 MB) and the pymavlink dialects that neither the
# bridge nor mavutil uses (~60 MB; kept: minimal, standard, common, development, ardupilotmega).
RUN --mount=type=bind,source=docker/wheels,target=/wheels \
    set -eu; \
    if ls /wheels/*.whl >/dev/null 2>&1; then set -- --no-index --find-links /wheels; \
        echo "pip: offline, from docker/wheels"; else set --; echo "pip: from the package index"; fi; \
    python3 -c 'import tomllib; p = tomllib.load(open("pyproject.toml", "rb"))["project"]; \
print("\n".join(p["dependencies"] + p["optional-dependencies"]["view"]))' > /tmp/requirements.txt; \
    pip install "$@" --only-binary=:all: -r /tmp/requirements.txt; \
    rm /tmp/requirements.txt; \
    site="$(python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"; \
    find "$site" -depth -type d -name tests -exec rm -rf {} +; \
    for d in "$site/pymavlink/dialects/v10" "$site/pymavlink/dialects/v20"; do \
        find "$d" "$d/__pycache__" -maxdepth 1 -type f -regextype posix-extended \
            ! -regex '.*/(__init__|minimal|standard|common|development|ardupilotmega)(\.cpython-3[0-9]+)?\.(py|pyc|xml)' \
            -delete; \
    done
COPY README.md ./
COPY tricopter_common ./tricopter_common
COPY plant ./plant
COPY autopilot ./autopilot
COPY gcs_bridge ./gcs_bridge
COPY sitl ./sitl
# The project (not editable), then the sources go.
RUN --mount=type=bind,source=docker/wheels,target=/wheels \
    set -eu; \
    if ls /wheels/*.whl >/dev/null 2>&1; then set -- --no-index --find-links /wheels; else set --; fi; \
    pip install "$@" --no-deps . && pip check; \
    rm -rf /src
WORKDIR /home/sitl
# Compile every kernel now into NUMBA_CACHE_DIR; a process on the same CPU model loads them.
USER 10001:0
RUN python -m sitl.warm_jit && chmod -R g+rwX /var/cache/numba
USER 10001:10001
# Healthy: the bridge's HEARTBEAT is on the wire, STANDBY or ACTIVE (the bridge sends a copy to
# its --heartbeat-mirror port, where the check listens: sitl/healthcheck.py); in an autopilot or
# plant container: its Zenoh router port listens / it is connected to it. No capability needed.
HEALTHCHECK --interval=5s --timeout=5s --start-period=60s --retries=3 \
    CMD ["tricopter-healthcheck"]
# The live view (tricopter-view, or the launcher with VIEW_PORT set): listening on all of the
# container's addresses (VIEW_HOST), published by `-p 127.0.0.1:8765:8765` or the compose files.
EXPOSE 8765/tcp
# The whole vehicle; the environment sets VEHICLE_ID, SIM_SPEED, GCS_HOST, API_HOST, LOG_LEVEL and
# VIEW_PORT (unset: no view).
CMD ["tricopter-sitl", "--heartbeat-mirror", "127.0.0.1:14599"]
