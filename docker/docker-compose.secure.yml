# Secure mode of docker-compose.yml (README "Securing the link"): the router requires a user + password
# from every session and enforces the ACL generated for vehicle uav1 (its gateway alone may put its
# commands, its plant alone its state, the healthcheck's observer only reads); the REST API, which would
# bypass the ACL, is served inside the router container only (its healthcheck) and not published.
#
#   qdelay-sitl credentials --out docker/secrets --vehicle uav1 --observer health \
#       --zenohd-config --secrets-at /opt/qdelay-sitl/secrets
#   sudo chown -R 1000:1000 docker/secrets   # plant and gateway run as uid 1000; files stay 0600
#   docker compose -f docker/docker-compose.yml -f docker/docker-compose.secure.yml --profile gcs up --build
#
# Plant and gateway get qdelay_sitl/configs/sitl-secure mounted over configs/sitl: the same flights, with username +
# password_file (the passwords stay in docker/secrets, never in this file or on a command line).
# Validated without a Docker engine by tests/test_docker_compose.py; run once on a real engine with the
# offline images (2026-12-16): healthy, flown from the host (observer login), every exit code 0.

x-secure: &secure
  volumes:
    - ../qdelay_sitl/configs/sitl-secure:/opt/qdelay-sitl/configs/sitl:ro
    - ./secrets:/opt/qdelay-sitl/secrets:ro
  environment:
    QDELAY_HEALTH_USER: health.observer
    QDELAY_HEALTH_PASSWORD_FILE: /opt/qdelay-sitl/secrets/health.observer.password

services:
  router:
    command: ["-c", "/opt/qdelay-sitl/secrets/zenohd.json5", "--rest-http-port", "127.0.0.1:8000"]
    volumes:
      - ./secrets:/opt/qdelay-sitl/secrets:ro
    ports: !override
      - "127.0.0.1:7447:7447/tcp"   # host-side clients log in too (e.g. operator tools as <name>.observer)
  plant: *secure
  gateway: *secure
  plant-delay-0.2: *secure
  gateway-delay-0.2: *secure
  plant-delay-0.4: *secure
  gateway-delay-0.4: *secure
  plant-delay-variable: *secure
  gateway-delay-variable: *secure
  plant-gcs: *secure
  gateway-gcs: *secure
  plant-gcs-delay-0.2: *secure
  gateway-gcs-delay-0.2: *secure
  plant-gcs-delay-variable: *secure
  gateway-gcs-delay-variable: *secure
  plant-full-delay-0.2: *secure
  gateway-full-delay-0.2: *secure
  plant-gcs-full-delay-0.2: *secure
  gateway-gcs-full-delay-0.2: *secure
