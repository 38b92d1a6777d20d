# qdelay-sitl image: plant and gateway processes (console scripts qdelay-plant, qdelay-gateway, qdelay-sitl).
# Build from the repository root (the compose file does this):
#   docker build -f docker/Dockerfile -t qdelay-sitl .
# The configs ship inside the package (qdelay_sitl/configs, package data), so `pip install .` is all the
# image needs: commands name SITL configs and scenarios by name ("--config docker --scenario table2/0.2").
# Optionally mount a directory laid out like configs/ at /opt/qdelay-sitl/configs (QDELAY_SITL_CONFIG_DIR):
# its files override the shipped ones of the same name, file by file, without a rebuild.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# Non-root user; numba's and matplotlib's caches go to its home (site-packages is not writable by it).
RUN useradd --create-home --uid 1000 --user-group --shell /usr/sbin/nologin qdelay
ENV QDELAY_SITL_CONFIG_DIR=/opt/qdelay-sitl/configs \
    NUMBA_CACHE_DIR=/home/qdelay/.cache/numba \
    MPLCONFIGDIR=/home/qdelay/.cache/matplotlib

# Only what the build needs (see Dockerfile.dockerignore), then a regular (non-editable) install.
WORKDIR /tmp/qdelay-sitl-src
COPY pyproject.toml README.md LICENSE ./
COPY qdelay_sitl ./qdelay_sitl
COPY plant ./plant
COPY gateway ./gateway
RUN pip install . \
    && cd / && rm -rf /tmp/qdelay-sitl-src

# empty unless mounted: then an overlay over the shipped configs (qdelay_sitl/config_paths.py)
RUN mkdir -p /opt/qdelay-sitl/configs
WORKDIR /opt/qdelay-sitl
USER qdelay

CMD ["qdelay-sitl", "--help"]
