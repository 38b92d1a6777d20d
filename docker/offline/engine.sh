#!/usr/bin/env bash
# Start or stop a private Docker engine (Debian's docker.io dockerd) for the compose test and CI.
#
#   docker/offline/engine.sh start    # prints nothing if an engine already answers; else starts dockerd
#   docker/offline/engine.sh stop     # stops only the dockerd this script started (by its pid file)
#
# The pid file and the daemon's log are under ${QDELAY_SITL_CACHE:-~/.cache/qdelay-sitl}/engine/.
#
# CPU weight: on cgroup v1 (cgroupfs) every container lives under one "docker" cgroup whose cpu.shares
# (1024) equals the weight of ONE nice-0 host process, so router + plant + gateway together competed like
# a single process: on a loaded 2-core machine the 250 Hz loops then stalled past the plant's 0.25 s
# watchdog (failsafe seconds into a flight). While this engine runs, the group weighs as much as the three
# processes it holds (3 x 1024); stop puts 1024 back.
set -euo pipefail
shares=/sys/fs/cgroup/cpu/docker/cpu.shares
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
        if docker info >/dev/null 2>&1; then
            if [[ -d /sys/fs/cgroup/cpu ]]; then  # cgroup v1, as on this machine kind
                mkdir -p "$(dirname "$shares")" && echo 3072 >"$shares" || true
            fi
            echo "engine: dockerd started (pid $(cat "$pidfile"))"
            exit 0
        fi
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
    [[ -f "$shares" ]] && echo 1024 >"$shares" 2>/dev/null || true
    echo "engine: dockerd stopped"
    ;;
*) echo "usage: $0 start|stop" >&2; exit 2 ;;
esac
