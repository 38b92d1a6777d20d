#!/usr/bin/env bash
# Build zenohd and its REST plugin (libzenoh_plugin_rest.so) from the Rust crate registry, cached by
# version under ${QDELAY_SITL_CACHE:-~/.cache/qdelay-sitl}/zenohd-<version>/{bin,lib}.
# A second call with the same version finds the cache and returns at once.
#
#   docker/offline/build-zenohd.sh [version]      # default 1.10.2 (the eclipse-zenoh pin)
#
# Profile: the published crates carry no [profile] (the zenoh workspace's fat-LTO release profile is not
# published), so cargo's release defaults apply: no LTO, 16 codegen units, no debug info; set here
# explicitly so a user's ~/.cargo/config cannot make the build slower. Override with the usual
# CARGO_PROFILE_RELEASE_* variables (both crates must be built with the same compiler and zenoh features).
set -euo pipefail
version="${1:-${ZENOH_VERSION:-1.10.2}}"
cache="${QDELAY_SITL_CACHE:-$HOME/.cache/qdelay-sitl}"
out="$cache/zenohd-$version"
if [[ -x "$out/bin/zenohd" && -f "$out/lib/libzenoh_plugin_rest.so" ]]; then
    echo "zenohd $version: cached in $out"
    exit 0
fi
command -v cargo >/dev/null || { echo "build-zenohd: cargo not found (install Rust: rustup.rs)" >&2; exit 2; }
export CARGO_PROFILE_RELEASE_LTO="${CARGO_PROFILE_RELEASE_LTO:-false}"
export CARGO_PROFILE_RELEASE_CODEGEN_UNITS="${CARGO_PROFILE_RELEASE_CODEGEN_UNITS:-16}"
export CARGO_PROFILE_RELEASE_DEBUG=0
export CARGO_INCREMENTAL=0
# one target dir for both crates: the zenoh crates they share compile once
export CARGO_TARGET_DIR="$cache/cargo-target-$version"
work="$cache/build-$version"
mkdir -p "$work" "$out/lib"
t0=$SECONDS
cargo install zenohd --version "=$version" --locked --root "$work/install"
t1=$SECONDS
echo "zenohd $version: binary in $((t1 - t0)) s"
# The plugin is a library crate (cdylib), which cargo install does not build: fetch its published
# source through a throw-away manifest, then build it in place with its own lock file.
fetcher="$work/fetch"
mkdir -p "$fetcher/src"
cat >"$fetcher/Cargo.toml" <<TOML
[package]
name = "fetch-zenoh-plugin-rest"
version = "0.0.0"
edition = "2021"
publish = false
[dependencies]
zenoh-plugin-rest = "=$version"
TOML
: >"$fetcher/src/lib.rs"
cargo fetch --manifest-path "$fetcher/Cargo.toml"
src="$(ls -d "${CARGO_HOME:-$HOME/.cargo}"/registry/src/*/zenoh-plugin-rest-"$version" | head -n1)"
# Resolve the plugin against zenohd's own lock file (the same workspace release): the zenoh crates both
# link then have the same versions, which the plugin loader's compatibility check wants, and the ~300
# crates zenohd compiled are reused from the shared target dir instead of compiling the plugin's own
# lock (other patch versions: a second full build). Crates only the plugin needs are added to it.
zenohd_src="$(ls -d "${CARGO_HOME:-$HOME/.cargo}"/registry/src/*/zenohd-"$version" | head -n1)"
cp "$zenohd_src/Cargo.lock" "$src/Cargo.lock"
cargo build --release --lib --manifest-path "$src/Cargo.toml"
t2=$SECONDS
echo "zenoh-plugin-rest $version: library in $((t2 - t1)) s"
install -D -m 0755 "$work/install/bin/zenohd" "$out/bin/zenohd"
install -m 0644 "$CARGO_TARGET_DIR/release/libzenoh_plugin_rest.so" "$out/lib/"
strip "$out/bin/zenohd" "$out/lib/libzenoh_plugin_rest.so" 2>/dev/null || true
echo "zenohd $version: built in $((t2 - t0)) s -> $out"
