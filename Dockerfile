# attctl: the controller daemon, the SITL plant and the demo in one small image (README, "Docker").
#
#   docker build -t attctl .                          # podman/buildah: add --format docker (HEALTHCHECK)
#   docker run --rm -v "$PWD/demo-out:/home/attctl/demo-out" attctl               # the demo (CMD)
#   docker run --rm attctl demo --duration 5 --law all
#   docker run -d --name attctl-sitl --network host attctl sitl                # plant on udp 127.0.0.1:4560
#   docker run -d --name attctl-run  --network host attctl run --set mode=TRAJECTORY --set safety.auto_arm=true
#
# Every attctl socket is on loopback, so the daemon and the SITL must share a network namespace:
# --network host (both) or --network container:attctl-sitl (the daemon joins the SITL's).
# The dependencies are the lock requirements/image.txt (`make lock`: the runtime dependencies with the
# plot and mcap extras, every file checked against its hash); attctl itself is built from the source
# tree with the locked build backend, fetching nothing more.

# ---- build: a virtual environment with the locked dependencies and attctl
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore
RUN python -m venv /opt/attctl
COPY requirements/image.txt /tmp/image.txt
RUN /opt/attctl/bin/pip install --no-cache-dir --require-hashes --only-binary=:all: -r /tmp/image.txt
WORKDIR /src
COPY pyproject.toml README.md ./
COPY configs ./configs
COPY attctl ./attctl
COPY sitl ./sitl
# attctl alone (its dependencies are all locked above); a smoke test; then what only the build needs
# leaves the environment: pip and setuptools, and the test suites that numpy and others ship.
# /opt/attctl/configs: the shipped configs (package data, attctl.config.sections.packaged_configs(); `python -I`: not
# the source tree in the working directory).
RUN /opt/attctl/bin/pip install --no-cache-dir --no-deps --no-build-isolation . \
    && /opt/attctl/bin/pip check \
    && /opt/attctl/bin/attctl --help > /dev/null \
    && /opt/attctl/bin/pip uninstall --yes --quiet setuptools pip \
    && find /opt/attctl/lib -depth -type d -name tests -path '*/site-packages/*' -exec rm -rf {} + \
    && ln -s "$(/opt/attctl/bin/python -I -c 'from attctl.config.schema import packaged_configs; print(packaged_configs())')" \
        /opt/attctl/configs \
    && /opt/attctl/bin/python -I -c 'import pathlib; from sitl.montecarlo.config import DEFAULT_CONFIG as c; \
        p = pathlib.Path("/opt/attctl/configs/montecarlo.yaml").resolve(); \
        assert c.is_file() and p == pathlib.Path(str(c)) and "/site-packages/" in str(p), p'

# ---- runtime: the virtual environment only, a non-root user
FROM python:3.11-slim AS runtime
LABEL org.opencontainers.image.title="attctl" \
      org.opencontainers.image.description="MAVLink attitude-controller service (NFTBSC) with a bundled SITL plant" \
      org.opencontainers.image.licenses="MIT"
ENV PATH=/opt/attctl/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    MPLBACKEND=Agg \
    MPLCONFIGDIR=/tmp/matplotlib
RUN groupadd --gid 10001 attctl && useradd --create-home --uid 10001 --gid 10001 --shell /usr/sbin/nologin attctl
COPY --from=build /opt/attctl /opt/attctl
USER 10001:10001
WORKDIR /home/attctl
# ground stations (the daemon sends to 14550), offboard apps (14540), the daemon's own GCS and
# offboard ports (18570, 14580), the SITL (4560), Zenoh telemetry (7447/tcp)
EXPOSE 14550/udp 14540/udp 18570/udp 14580/udp 4560/udp 7447/tcp
# `attctl run`: a MAVLink HEARTBEAT to the daemon's GCS port must be answered; demo and sitl: healthy while running
HEALTHCHECK --interval=30s --timeout=10s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import sys; from attctl.demo.health import healthcheck; sys.exit(healthcheck())"]
ENTRYPOINT ["attctl"]
CMD ["demo"]
