#!/usr/bin/env bash
# CI provisioning for the live compose test (tests/test_docker_live.py), run by `make docker-images`:
# installs Debian's docker.io and debootstrap when missing (root + apt only), starts a Docker engine if
# none answers, builds the offline images (build-images.sh: cached, seconds when warm) and stops the
# engine again if it started it. On a machine where this cannot run (no root, no apt, no cargo) it says
# why and exits 0: the test then skips, or fails under QDELAY_SITL_REQUIRE_DOCKER=1.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
say() { echo "docker-images: $*" >&2; }
if [[ "$(id -u)" != 0 ]]; then say "not root: skipped (the engine and debootstrap need root)"; exit 0; fi
need=()
command -v dockerd >/dev/null || need+=(docker.io)
command -v debootstrap >/dev/null || need+=(debootstrap)
if ((${#need[@]})); then
    if ! command -v apt-get >/dev/null; then say "no apt-get to install ${need[*]}: skipped"; exit 0; fi
    say "installing ${need[*]}"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}" >&2 \
        || { apt-get update -q >&2 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}" >&2; }
fi
export PATH="$PATH:$HOME/.cargo/bin"
if ! command -v cargo >/dev/null; then say "no cargo (Rust) to build zenohd: skipped"; exit 0; fi
started=0
if ! docker info >/dev/null 2>&1; then "$here/engine.sh" start >&2; started=1; fi
trap '[[ $started == 1 ]] && "$here/engine.sh" stop >&2' EXIT
t0=$SECONDS
"$here/build-images.sh" >/dev/null
say "offline images ready in $((SECONDS - t0)) s"
