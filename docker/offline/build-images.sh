#!/usr/bin/env bash
# Build the two images the compose file pulls from a registry, from Debian packages and Rust crates:
#   QDELAY_BASE_IMAGE   = qdelay-sitl/base:bookworm-py3.11   (for python:3.11-slim; build-base.sh)
#   QDELAY_ROUTER_IMAGE = qdelay-sitl/zenohd:<version>       (for eclipse/zenoh:<version>; build-zenohd.sh)
# Everything is cached (rootfs tarball, zenohd binaries under ~/.cache/qdelay-sitl, the images in the
# engine), so a second call costs seconds. Prints the variables for docker compose on its last lines:
#
#   sudo docker/offline/build-images.sh > /tmp/images.env && set -a && . /tmp/images.env && set +a
#   docker compose -f docker/docker-compose.yml --profile gcs up --build
#
# Needs root, debootstrap, cargo (Rust >= 1.75) and a running Docker engine (docker/offline/engine.sh).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
version="${ZENOH_VERSION:-1.10.2}"
base="${QDELAY_BASE_IMAGE_OFFLINE:-qdelay-sitl/base:bookworm-py3.11}"
router="${QDELAY_ROUTER_IMAGE_OFFLINE:-qdelay-sitl/zenohd:$version}"
cache="${QDELAY_SITL_CACHE:-$HOME/.cache/qdelay-sitl}"

# the cargo build (CPU) runs while debootstrap (network, disk) makes the base
zenohd_pid=
if ! docker image inspect "$router" >/dev/null 2>&1; then
    "$here/build-zenohd.sh" "$version" >&2 &
    zenohd_pid=$!
    trap 'kill "$zenohd_pid" 2>/dev/null || true' EXIT  # a failed base build stops cargo too
fi
"$here/build-base.sh" "$base" >&2
if [[ -n "$zenohd_pid" ]]; then
    wait "$zenohd_pid"
    trap - EXIT
    t0=$SECONDS
    docker build -q -f "$here/Dockerfile.router" --build-arg BASE_IMAGE="$base" -t "$router" \
        "$cache/zenohd-$version" >&2
    echo "router image $router: built in $((SECONDS - t0)) s" >&2
else
    echo "router image $router: present" >&2
fi
echo "QDELAY_BASE_IMAGE=$base"
echo "QDELAY_ROUTER_IMAGE=$router"
