# SITL in containers: a Zenoh router (zenohd), the plant and the gateway as separate containers talking
# over Zenoh, MAVLink for a ground station on the host. See README "SITL with docker compose".
#
#   docker compose -f docker/docker-compose.yml --profile delay-0.2 up --build
#   docker compose -f docker/docker-compose.yml --profile '*' down     # stops every service, any profile
#
# Pick exactly one profile: gcs, gcs-delay-0.2, gcs-delay-variable (a ground-station session: landed,
# disarmed, MAVLink on 14550/14540), fleet (4 vehicles uav1..uav4 for one ground station: 14550 and
# 14540-14543) or delay-0, delay-0.2, delay-0.4, delay-variable (the Table 2 flight, no MAVLink); the full
# split (motor commands across the delayed link, --split full): full-delay-0.2 and gcs-full-delay-0.2. Each starts
# its own plant + gateway pair (vehicle uav1 first) and uses the same MAVLink ports, so two profiles at once
# would fight over them. The router has no profile and starts with any of them.
# Validated without a Docker engine by tests/test_docker_compose.py (Compose v2 binary from compose-go).
# Secure mode (login + access control on the router): add -f docker/docker-compose.secure.yml (see there).
#
# Variables (environment or docker/.env); the defaults are the public images, so with a registry nothing
# needs setting. Without one, docker/offline/build-images.sh builds both from Debian packages and crates
# and prints the two assignments to use:
#   QDELAY_BASE_IMAGE   base of our image (python:3.11-slim)
#   QDELAY_ROUTER_IMAGE the Zenoh router (eclipse/zenoh:1.10.2)
#   QDELAY_SITL_OUT     host folder for the flights' logs and results (./out beside this file); each
#                       profile writes its own subfolder: plant.npz, gateway.npz, results.json (delay
#                       profiles), mavlink.tlog (gcs profiles). Anyone may own it: the image's entrypoint
#                       (docker/entrypoint.py) runs the processes as the folder's owner (as uid 1000, the
#                       image's user, when root owns it), giving them the profile's subfolder first. A folder
#                       its owner may not write (chmod a-w) or a read-only mount stops the service at once
#                       (exit 2, the error names the folder and the fix), before anything flies.
#   QDELAY_SITL_UID, QDELAY_SITL_GID   run the processes as this uid / gid instead (e.g. your own: id -u)
#
# Real-time scheduling: the processes ask for SCHED_FIFO (qdelay_sitl/rt_sched.py) and fall back to the
# normal scheduler, logged, when refused (the default here). docker/docker-compose.rt.yml asks for it: an
# rtprio limit for the unprivileged runtime user (needs an engine allowed to raise it: on a host where
# dockerd's own hard limit is 0 runc refuses to start the container, "error setting rlimit type 14") and,
# for cgroup v1 with RT group scheduling, a real-time budget per service (dockerd --cpu-rt-runtime=950000).
name: qdelay-sitl

# Shared by every plant and gateway service.
x-sitl: &sitl
  image: qdelay-sitl:0.1.0
  init: true
  restart: "no"
  stop_signal: SIGTERM          # both processes shut down cleanly on SIGTERM, well within the grace below
  stop_grace_period: 10s
  depends_on:
    router:
      condition: service_healthy
  # Optional: the repo's configs as an overlay (QDELAY_SITL_CONFIG_DIR of the image), so edits there need
  # no rebuild. Without this mount the image flies its shipped configs (package data), the same files.
  volumes:
    - ../qdelay_sitl/configs:/opt/qdelay-sitl/configs:ro
    - ${QDELAY_SITL_OUT:-./out}:/opt/qdelay-sitl/out     # logs and results of each profile
  environment: &sitl_env
    QDELAY_HEALTH_ROUTER: tcp/router:7447
    QDELAY_SITL_UID: ${QDELAY_SITL_UID:-}
    QDELAY_SITL_GID: ${QDELAY_SITL_GID:-}
    # named in the processes' errors about the out folder: where it is on the host
    QDELAY_SITL_OUT_HINT: "the host folder ${QDELAY_SITL_OUT:-docker/out} (QDELAY_SITL_OUT)"

# Healthcheck of our services: a short-lived Zenoh client asks the router whether the process's
# liveliness token (qdelay/<vehicle>/alive/<role>, declared once the process is up) is present; with
# QDELAY_HEALTH_USER set (docker-compose.secure.yml) it logs in as that read-only observer first.
x-alive-check: &alive_check >-
  import json,os,sys,zenoh;
  c=zenoh.Config();
  c.insert_json5('mode','"client"');
  c.insert_json5('connect/endpoints',json.dumps([os.environ.get('QDELAY_HEALTH_ROUTER','tcp/router:7447')]));
  c.insert_json5('scouting/multicast/enabled','false');
  u=os.environ.get('QDELAY_HEALTH_USER');
  u and c.insert_json5('transport/auth/usrpwd/user',json.dumps(u));
  u and c.insert_json5('transport/auth/usrpwd/password',json.dumps(open(os.environ['QDELAY_HEALTH_PASSWORD_FILE']).read().strip()));
  s=zenoh.open(c);
  r=list(s.liveliness().get(sys.argv[1],timeout=2.0));
  s.close();
  sys.exit(0 if any(x.ok is not None for x in r) else 1)

# One image for every service: only the plant services (one per profile) build it; the gateways use the
# image that build produced (pull_policy never), so `up --build` builds once and leaves no duplicate.
x-plant: &plant
  <<: *sitl
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      BASE_IMAGE: ${QDELAY_BASE_IMAGE:-python:3.11-slim}
  healthcheck:
    test: ["CMD", "python", "-c", *alive_check, "qdelay/uav1/alive/plant"]
    interval: 10s
    timeout: 8s
    retries: 3
    start_period: 60s           # numba compiles the kernels before the token is declared

x-gateway: &gateway
  <<: *sitl
  pull_policy: never
  # MAVLink for a ground station on the host. With the gateway listening in the container
  # (udpin:0.0.0.0:14550 / udpin:0.0.0.0:14540) these published ports let QGroundControl and
  # MAVSDK on the host reach it at 127.0.0.1:14550 / :14540. Alternatively the gateway sends to the
  # host (udpout:host.docker.internal:14550, PX4's default arrangement): extra_hosts makes that name
  # resolve on Linux too; then drop the 14550 mapping, or it occupies QGroundControl's own listening port.
  ports:
    - "127.0.0.1:14550:14550/udp"
    - "127.0.0.1:14540:14540/udp"
  extra_hosts:
    - "host.docker.internal:host-gateway"
  healthcheck:
    test: ["CMD", "python", "-c", *alive_check, "qdelay/uav1/alive/gateway"]
    interval: 10s
    timeout: 8s
    retries: 3
    start_period: 60s

services:
  router:
    image: ${QDELAY_ROUTER_IMAGE:-eclipse/zenoh:1.10.2}   # same version as the eclipse-zenoh pin in pyproject.toml
    command: ["-l", "tcp/0.0.0.0:7447", "--rest-http-port", "8000", "--no-multicast-scouting"]
    # zenohd 1.10.2 installs no signal handler (its main thread parks), so any stop signal kills it and
    # the container exits 143. This shell (both images have /bin/sh and /zenohd) runs it as a child and
    # reports a requested stop (SIGTERM/SIGINT) as exit 0; a zenohd that dies by itself keeps its status.
    entrypoint:
      - /bin/sh
      - -c
      - '/zenohd "$$@" & pid=$$!; trap "kill -TERM $$pid; wait $$pid; exit 0" TERM INT; wait $$pid'
      - zenohd
    init: true
    stop_signal: SIGTERM
    restart: unless-stopped
    ports:
      - "127.0.0.1:7447:7447/tcp"   # host-side Zenoh clients (e.g. qdelay-sitl relay, your own tools)
      - "127.0.0.1:8000:8000/tcp"   # REST admin space: curl 'http://127.0.0.1:8000/@/*/router'
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/*/router"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 5s

  # --- profile delay-0: no injected delay (Table 2, row 0) ---
  plant:
    <<: *plant
    profiles: ["delay-0"]
    command: ["qdelay-plant", "--config", "docker", "--scenario", "table2/0", "--out", "/opt/qdelay-sitl/out/delay-0"]
  gateway:
    <<: *gateway
    profiles: ["delay-0"]
    command: ["qdelay-gateway", "--config", "docker", "--scenario", "table2/0", "--out", "/opt/qdelay-sitl/out/delay-0", "--result"]

  # --- profile delay-0.2: constant 0.2 s (Table 2, row 0.2) ---
  plant-delay-0.2:
    <<: *plant
    profiles: ["delay-0.2"]
    command: ["qdelay-plant", "--config", "docker", "--scenario", "table2/0.2", "--out", "/opt/qdelay-sitl/out/delay-0.2"]
  gateway-delay-0.2:
    <<: *gateway
    profiles: ["delay-0.2"]
    command: ["qdelay-gateway", "--config", "docker", "--scenario", "table2/0.2", "--out", "/opt/qdelay-sitl/out/delay-0.2", "--result"]

  # --- profile delay-0.4: constant 0.4 s (Table 2, row 0.4) ---
  plant-delay-0.4:
    <<: *plant
    profiles: ["delay-0.4"]
    command: ["qdelay-plant", "--config", "docker", "--scenario", "table2/0.4", "--out", "/opt/qdelay-sitl/out/delay-0.4"]
  gateway-delay-0.4:
    <<: *gateway
    profiles: ["delay-0.4"]
    command: ["qdelay-gateway", "--config", "docker", "--scenario", "table2/0.4", "--out", "/opt/qdelay-sitl/out/delay-0.4", "--result"]

  # --- profile delay-variable: the paper's variable delay, 0-0.8 s (Table 2, row variable) ---
  plant-delay-variable:
    <<: *plant
    profiles: ["delay-variable"]
    command: ["qdelay-plant", "--config", "docker", "--scenario", "table2/variable", "--out", "/opt/qdelay-sitl/out/delay-variable"]
  gateway-delay-variable:
    <<: *gateway
    profiles: ["delay-variable"]
    command: ["qdelay-gateway", "--config", "docker", "--scenario", "table2/variable", "--out", "/opt/qdelay-sitl/out/delay-variable", "--result"]

  # --- profile gcs: ground-station session (vehicle landed and disarmed; fly it from QGroundControl) ---
  plant-gcs:
    <<: *plant
    profiles: ["gcs"]
    command: ["qdelay-plant", "--config", "docker-gcs", "--scenario", "sitl", "--out", "/opt/qdelay-sitl/out/gcs"]
  gateway-gcs:
    <<: *gateway
    profiles: ["gcs"]
    command: ["qdelay-gateway", "--config", "docker-gcs", "--scenario", "sitl", "--out", "/opt/qdelay-sitl/out/gcs"]

  # --- profile gcs-delay-0.2: ground-station session (vehicle landed and disarmed; fly it from QGroundControl) ---
  plant-gcs-delay-0.2:
    <<: *plant
    profiles: ["gcs-delay-0.2"]
    command: ["qdelay-plant", "--config", "docker-gcs", "--scenario", "sitl_delay_0.2", "--out", "/opt/qdelay-sitl/out/gcs-delay-0.2"]
  gateway-gcs-delay-0.2:
    <<: *gateway
    profiles: ["gcs-delay-0.2"]
    command: ["qdelay-gateway", "--config", "docker-gcs", "--scenario", "sitl_delay_0.2", "--out", "/opt/qdelay-sitl/out/gcs-delay-0.2"]

  # --- profile gcs-delay-variable: ground-station session (vehicle landed and disarmed; fly it from QGroundControl) ---
  plant-gcs-delay-variable:
    <<: *plant
    profiles: ["gcs-delay-variable"]
    command: ["qdelay-plant", "--config", "docker-gcs", "--scenario", "sitl_delay_variable", "--out", "/opt/qdelay-sitl/out/gcs-delay-variable"]
  gateway-gcs-delay-variable:
    <<: *gateway
    profiles: ["gcs-delay-variable"]
    command: ["qdelay-gateway", "--config", "docker-gcs", "--scenario", "sitl_delay_variable", "--out", "/opt/qdelay-sitl/out/gcs-delay-variable"]

  # --- profile full-delay-0.2: the full split (issue 22): the gateway sends motor commands (rotor speeds) across
  # the link, 0.2 s on them (eq (2) as written, both loops delayed), Table 2 row 0.2 with the full split's
  # controller (measured_full: told the plant's echo of the motor command's age, checked against the body rates;
  # --split full picks it) ---
  plant-full-delay-0.2:
    <<: *plant
    profiles: ["full-delay-0.2"]
    command: ["qdelay-plant", "--config", "docker", "--scenario", "table2/0.2", "--split", "full", "--out", "/opt/qdelay-sitl/out/full-delay-0.2"]
  gateway-full-delay-0.2:
    <<: *gateway
    profiles: ["full-delay-0.2"]
    command: ["qdelay-gateway", "--config", "docker", "--scenario", "table2/0.2", "--split", "full", "--out", "/opt/qdelay-sitl/out/full-delay-0.2", "--result"]

  # --- profile gcs-full-delay-0.2: ground-station session in the full split, 0.2 s on the motor commands ---
  plant-gcs-full-delay-0.2:
    <<: *plant
    profiles: ["gcs-full-delay-0.2"]
    command: ["qdelay-plant", "--config", "docker-gcs", "--scenario", "sitl_delay_0.2", "--split", "full", "--out", "/opt/qdelay-sitl/out/gcs-full-delay-0.2"]
  gateway-gcs-full-delay-0.2:
    <<: *gateway
    profiles: ["gcs-full-delay-0.2"]
    command: ["qdelay-gateway", "--config", "docker-gcs", "--scenario", "sitl_delay_0.2", "--split", "full", "--out", "/opt/qdelay-sitl/out/gcs-full-delay-0.2"]

  # --- profile fleet: 4 vehicles uav1..uav4 (issue 10), one plant and one gateway container, landed and
  # disarmed on a 3 m grid; fly them from QGroundControl (14550: all four, system ids 1-4) or MAVSDK
  # (14540 + i for vehicle i). The gateway uses the host's network (PX4 SITL's arrangement: each vehicle
  # sends from its own UDP socket to 127.0.0.1:14550 and :14540+i on the host) and reaches the router at its
  # published 127.0.0.1:7447. Open mode only: docker-compose.secure.yml does not cover it (a fleet's logins
  # are per vehicle, not supported yet). ---
  plant-fleet:
    <<: *plant
    profiles: ["fleet"]
    command: ["qdelay-plant", "--config", "docker-fleet", "--vehicles", "4", "--out", "/opt/qdelay-sitl/out/fleet"]
  gateway-fleet:
    <<: *gateway
    profiles: ["fleet"]
    network_mode: host
    ports: []
    extra_hosts: []
    environment:
      <<: *sitl_env
      QDELAY_HEALTH_ROUTER: tcp/127.0.0.1:7447
    command: ["qdelay-gateway", "--config", "docker-fleet", "--vehicles", "4", "--gcs-port", "14550", "--api-port-base", "14540", "--out", "/opt/qdelay-sitl/out/fleet"]
