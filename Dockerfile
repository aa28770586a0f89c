# attctl: the controller daemon, the SITL plant and the demo in one small image.
#
#   docker build -t attctl .
#   docker run --rm -v "$PWD/demo-out:/home/attctl/demo-out" attctl               # the demo (CMD)
#   docker run --rm attctl demo --duration 5 --law all
#   docker run -d --name attctl-sitl --network host attctl sitl                # plant on udp 127.0.0.1:4560
#   docker run -d --name attctl-run  --network host attctl run --set mode=TRAJECTORY --set safety.auto_arm=true
#
# Every attctl socket is on loopback, so the daemon and the SITL must share a network namespace:
# --network host (both) or --network container:attctl-sitl (the daemon joins the SITL's).
# Keep the install in step with `make demo` (pip install -e '.[test,plot]' in .venv).

# ---- build: a virtual environment with attctl and the plot extra, from the source tree
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/attctl
WORKDIR /src
COPY pyproject.toml README.md ./
COPY attctl ./attctl
COPY sitl ./sitl
RUN /opt/attctl/bin/pip install --no-cache-dir '.[plot]' \
    && /opt/attctl/bin/attctl --help > /dev/null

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
COPY configs /opt/attctl/configs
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
