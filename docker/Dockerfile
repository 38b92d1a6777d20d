# qdelay-sitl image: plant and gateway processes (console scripts qdelay-plant, qdelay-gateway, qdelay-sitl).
# Build from the repository root (the compose file does this):
#   docker build -f docker/Dockerfile -t qdelay-sitl .
# Without an image registry, build a compatible base from Debian's packages first (README "Without an image registry", docker/offline/)
# and pass it: --build-arg BASE_IMAGE=qdelay-sitl/base:bookworm-py3.11 (compose: QDELAY_BASE_IMAGE).
# The configs ship inside the package (qdelay_sitl/configs, package data), so `pip install .` is all the
# image needs: commands name SITL configs and scenarios by name ("--config docker --scenario table2/0.2").
# Optionally mount a directory laid out like configs/ at /opt/qdelay-sitl/configs (QDELAY_SITL_CONFIG_DIR):
# its files override the shipped ones of the same name, file by file, without a rebuild.
#
# Two stages: "build" installs the package into a virtual environment with the pinned versions of
# docker/constraints.txt (CI's own venv installs with the same file); the runtime stage copies only that
# environment (no pip, no build backend, no test extras) and compiles the numba kernels into the runtime
# user's cache, so a container's first start does not compile (the plant's watchdog would trip).
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1
RUN python -m venv /opt/venv
WORKDIR /tmp/qdelay-sitl-src
COPY docker/constraints.txt ./
# dependencies first (their own layer: a source edit does not reinstall numpy and numba)
RUN /opt/venv/bin/pip install --requirement constraints.txt
# only what the package needs (see .dockerignore), then a regular (non-editable) install
COPY pyproject.toml README.md LICENSE ./
COPY qdelay_sitl ./qdelay_sitl
COPY plant ./plant
COPY gateway ./gateway
RUN /opt/venv/bin/pip install --no-deps --constraint constraints.txt . \
    && /opt/venv/bin/pip check \
    && /opt/venv/bin/pip uninstall --yes pip setuptools wheel \
    && rm -rf /opt/venv/lib/python3*/site-packages/numpy/*/tests /opt/venv/lib/python3*/site-packages/numpy/tests \
              /opt/venv/lib/python3*/site-packages/scipy/*/tests /opt/venv/lib/python3*/site-packages/scipy/*/*/tests

FROM ${BASE_IMAGE}
ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PATH=/opt/venv/bin:$PATH
# Non-root user; numba's and matplotlib's caches go to its home (site-packages is not writable by it).
# The processes run as this user, or as the owner of the mounted out folder (docker/entrypoint.py).
RUN useradd --create-home --uid 1000 --user-group --shell /usr/sbin/nologin qdelay
ENV QDELAY_SITL_CONFIG_DIR=/opt/qdelay-sitl/configs \
    NUMBA_CACHE_DIR=/home/qdelay/.cache/numba \
    MPLCONFIGDIR=/home/qdelay/.cache/matplotlib
COPY --from=build /opt/venv /opt/venv
# configs: empty unless mounted (an overlay over the shipped configs, qdelay_sitl/config/paths.py);
# out: the flights' logs and results (the compose file mounts a host folder here)
RUN mkdir -p /opt/qdelay-sitl/configs /opt/qdelay-sitl/out && chown qdelay:qdelay /opt/qdelay-sitl/out
WORKDIR /opt/qdelay-sitl
USER qdelay
# Kernels compiled at build time, into the runtime user's cache (every config:scenario[:split] the compose file
# starts; the cache is keyed on the kernels' sources and on this machine's CPU).
COPY docker/warm_kernels.py /tmp/warm_kernels.py
RUN python /tmp/warm_kernels.py docker:table2/0 docker:table2/0.2 docker:table2/0.4 docker:table2/variable \
        docker-gcs:sitl docker-gcs:sitl_delay_0.2 docker-gcs:sitl_delay_variable \
        docker:table2/0.2:full docker-gcs:sitl_delay_0.2:full \
    && chmod -R a+rwX /home/qdelay/.cache
# The container starts as root only for the entrypoint: it gives the command's --out folder to the runtime
# user (the mounted folder's owner, else qdelay; the cache above is usable by any uid), drops to it, checks
# that it can write there (a clear error and exit 2 at once if not) and execs the command.
USER root
COPY docker/entrypoint.py /opt/qdelay-sitl/entrypoint.py
ENTRYPOINT ["/opt/venv/bin/python", "/opt/qdelay-sitl/entrypoint.py"]

CMD ["qdelay-sitl", "--help"]
