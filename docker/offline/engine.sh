#!/usr/bin/env bash
# Start or stop a private Docker engine (Debian's docker.io dockerd) for the compose test and CI.
#
#   docker/offline/engine.sh start    # prints nothing if an engine already answers; else starts dockerd
#   docker/offline/engine.sh stop     # stops only the dockerd this script started (by its pid file)
#
# The pid file and the daemon's log are under ${QDELAY_SITL_CACHE:-~/.cache/qdelay-sitl}/engine/.
set -euo pipefail
dir="${QDELAY_SITL_CACHE:-$HOME/.cache/qdelay-sitl}/engine"
pidfile="$dir/dockerd.pid"
case "${1:-}" in
start)
    if docker info >/dev/null 2>&1; then exit 0; fi
    command -v dockerd >/dev/null || { echo "engine: no dockerd (apt-get install docker.io)" >&2; exit 2; }
    [[ "$(id -u)" == 0 ]] || { echo "engine: starting dockerd needs root" >&2; exit 2; }
    mkdir -p "$dir"
    # own pid file so a system dockerd's /var/run/docker.pid is never touched by stop
    setsid dockerd --pidfile "$pidfile" >"$dir/dockerd.log" 2>&1 </dev/null &
    for _ in $(seq 1 60); do
        if docker info >/dev/null 2>&1; then echo "engine: dockerd started (pid $(cat "$pidfile"))"; exit 0; fi
        sleep 0.5
    done
    echo "engine: dockerd did not answer within 30 s; its log:" >&2
    tail -n 20 "$dir/dockerd.log" >&2
    exit 1
    ;;
stop)
    [[ -f "$pidfile" ]] || exit 0
    pid="$(cat "$pidfile")"
    if kill -0 "$pid" 2>/dev/null; then
        kill -TERM "$pid"
        for _ in $(seq 1 60); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
        kill -0 "$pid" 2>/dev/null && { echo "engine: dockerd $pid still running after 30 s" >&2; exit 1; }
    fi
    rm -f "$pidfile"
    echo "engine: dockerd stopped"
    ;;
*) echo "usage: $0 start|stop" >&2; exit 2 ;;
esac
