#!/usr/bin/env bash
# Build a python:3.11-slim-compatible base image from Debian's packages alone (no image registry):
# debootstrap a minimal bookworm root filesystem with python3 (3.11), venv and pip, then `docker import`.
# The root filesystem tarball is cached under ${QDELAY_SITL_CACHE:-~/.cache/qdelay-sitl}, keyed by the
# suite and package list, so a second build only re-imports it (seconds); an existing image is kept.
#
#   sudo docker/offline/build-base.sh [IMAGE]     # default qdelay-sitl/base:bookworm-py3.11
#
# Needs root (debootstrap), debootstrap and a Docker engine. MIRROR defaults to the mirror apt uses.
# The host's CA bundle is copied into the image (pip inside the build trusts what the host trusts:
# needed behind a TLS-intercepting proxy) and named by PIP_CERT / SSL_CERT_FILE.
set -euo pipefail
image="${1:-${QDELAY_BASE_IMAGE:-qdelay-sitl/base:bookworm-py3.11}}"
suite="${SUITE:-bookworm}"
# wget: the router image's healthcheck; ca-certificates: TLS for pip; tini is not needed (compose init)
packages="python3,python3-venv,python3-pip,ca-certificates,wget"
cache="${QDELAY_SITL_CACHE:-$HOME/.cache/qdelay-sitl}"
key="$(printf '%s %s' "$suite" "$packages" | sha256sum | cut -c1-12)"
tarball="$cache/rootfs-$suite-$key.tar"

if docker image inspect "$image" >/dev/null 2>&1 && [[ "${FORCE:-0}" != 1 ]]; then
    echo "base image $image: present"
    exit 0
fi
if [[ ! -f "$tarball" ]]; then
    command -v debootstrap >/dev/null || { echo "build-base: debootstrap not found (apt-get install debootstrap)" >&2; exit 2; }
    mirror="${MIRROR:-$(grep -hoE '^(URIs:|deb) +https?://[^ ]+' /etc/apt/sources.list /etc/apt/sources.list.d/*.sources 2>/dev/null \
        | grep -v security | head -n1 | awk '{print $2}' || true)}"
    mirror="${mirror:-http://deb.debian.org/debian}"
    mkdir -p "$cache"
    root="$(mktemp -d "$cache/rootfs.XXXXXX")"
    trap 'rm -rf "$root"' EXIT
    t0=$SECONDS
    debootstrap --variant=minbase --include="$packages" "$suite" "$root" "$mirror"
    # python:3.11-slim names: python, python3, pip, pip3 on PATH under /usr/local/bin
    ln -sf /usr/bin/python3 "$root/usr/local/bin/python"
    ln -sf /usr/bin/python3 "$root/usr/local/bin/python3"
    ln -sf /usr/bin/pip3 "$root/usr/local/bin/pip"
    ln -sf /usr/bin/pip3 "$root/usr/local/bin/pip3"
    if [[ -f /etc/ssl/certs/ca-certificates.crt ]]; then
        cp /etc/ssl/certs/ca-certificates.crt "$root/etc/ssl/certs/ca-certificates.crt"
    fi
    # what an image does not need: apt lists, caches, docs, man pages
    rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/cache/apt/archives/*.deb \
        "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/*
    tar --numeric-owner -C "$root" -cf "$tarball.tmp" .
    mv "$tarball.tmp" "$tarball"
    echo "base rootfs: debootstrap $suite in $((SECONDS - t0)) s -> $tarball"
fi
t1=$SECONDS
docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'ENV PIP_BREAK_SYSTEM_PACKAGES=1' \
    --change 'ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt' \
    --change 'ENV SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt' \
    --change 'CMD ["python3"]' \
    - "$image" <"$tarball" >/dev/null
echo "base image $image: imported in $((SECONDS - t1)) s"
