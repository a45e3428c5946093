# exoserve: the robot-model service in a container (Debian's Python, the project in a venv).
# Build: docker build -t exoserve:0.1.0 .   (the package version: compose and deploy/k8s name it)
# Run:   docker run -p 127.0.0.1:8000:8000 exoserve:0.1.0
ARG BASE=debian:bookworm-slim

FROM ${BASE} AS build
ENV DEBIAN_FRONTEND=noninteractive PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 \
    PIP_CERT=/etc/ssl/certs/ca-certificates.crt
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-venv python3-dev gcc libc6-dev ca-certificates libgomp1 binutils \
    && rm -rf /var/lib/apt/lists/*
COPY docker/ca-certificates/ /usr/local/share/ca-certificates/
RUN update-ca-certificates && python3 -m venv /opt/exoserve
WORKDIR /src
# The dependencies first, at the versions the tests ran (requirements/service.txt, made by
# scripts/lock), each checked against its hash, nothing resolved: this layer is rebuilt only
# when the lock changes. Then the project itself, with the pinned build backend.
COPY requirements/service.txt requirements/
RUN /opt/exoserve/bin/python -m pip install --no-compile --require-hashes --no-deps -r requirements/service.txt
COPY pyproject.toml setup.py README.md LICENSE ./
COPY exoserve ./exoserve
COPY docker/slim-venv docker/
# (gcc, libc6-dev and python3-dev above: setup.py compiles the planner's C modules, which the
# import check below requires (-I: from the venv, not from the source tree in /src); only their
# .so files reach the runtime stage. libgomp1: Pinocchio's and proxsuite's extension modules
# link the system's OpenMP library, and docker/slim-venv checks every link and imports them
# here; binutils: its strip.)
# Then only what the service runs (docker/slim-venv: no C++ headers, CMake files, static or
# unlinked libraries, debug symbols, third-party test suites, pip), checked to import; then byte-compiled
# once: on the read-only root no .pyc can be written, and compiling every module at each
# start took seconds. unchecked-hash: the .pyc files do not depend on the files' times.
RUN /opt/exoserve/bin/python -m pip install --no-compile --no-deps --no-build-isolation . \
    && /opt/exoserve/bin/python -m pip check \
    && /opt/exoserve/bin/python -I -c "from exoserve.planning import _bounds_barrier, _kkt_newton, _least_change_newton, _margin_curves, _matrix_fit, _reaching_barrier" \
    && bash docker/slim-venv /opt/exoserve \
    && find /opt/exoserve -name '__pycache__' -prune -exec rm -rf {} + \
    && /opt/exoserve/bin/python -m compileall -q -j 0 --invalidation-mode unchecked-hash /opt/exoserve/lib >/dev/null

FROM ${BASE}
# The source commit, reported by /metrics as exoserve_build_info{commit} (scripts/docker-smoke
# passes git's HEAD: --build-arg COMMIT=...).
ARG COMMIT=unknown
ENV DEBIAN_FRONTEND=noninteractive PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    PATH=/opt/exoserve/bin:$PATH \
    EXOSERVE_HOST=0.0.0.0 EXOSERVE_PORT=8000 EXOSERVE_WORKERS=1 EXOSERVE_BUILD_COMMIT=${COMMIT}
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 libgomp1 \
    && apt-get clean && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 exoserve \
    && useradd --system --uid 10001 --gid 10001 --no-create-home --shell /usr/sbin/nologin exoserve
COPY --from=build /opt/exoserve /opt/exoserve
# uid and gid 10001, as deploy/k8s/deployment.yaml's runAsUser and runAsGroup. Nothing is
# written outside /tmp: the image runs with a read-only root filesystem (compose read_only).
USER 10001:10001
WORKDIR /tmp
EXPOSE 8000
# A cheap check (bash's /dev/tcp, no new Python every time): GET /v1/health answers 200.
# Every second, so that the first check comes a second after the start, not at the first 10 s
# tick. While the container is young (PID 1 started under 30 s ago, the start period) a check
# that finds the port closed tries again every 0.1 s for about 2 s, so the container is healthy
# as soon as the service answers, not up to a second later: what HEALTHCHECK --start-interval
# (Docker 25) is for, which Debian 12's docker.io (20.10, the engine CI installs) refuses. Later
# checks try once, as before: a closed port fails at once. (/proc/1/stat's field 22: PID 1's
# start in 1/100 s since boot.) docs/deploy.md: the figures.
HEALTHCHECK --interval=1s --timeout=3s --start-period=30s --retries=3 \
    CMD ["bash", "-c", "read -r up _ </proc/uptime; s=$(</proc/1/stat); set -- ${s##*) }; n=1; (( ${up%.*} - ${20} / 100 < 30 )) && n=20; for ((i = 1; ; i++)); do { exec 3<>/dev/tcp/127.0.0.1/${EXOSERVE_PORT:-8000}; } 2>/dev/null && break; (( i < n )) || exit 1; sleep 0.1; done; printf 'GET /v1/health HTTP/1.0\\r\\n\\r\\n' >&3 && head -c 12 <&3 | grep -q ' 200'"]
CMD ["exoserve", "serve", "--host", "0.0.0.0"]
