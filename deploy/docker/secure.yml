# The compose stack over mutual TLS with the least-privilege access-control list:
#   docker compose -f docker-compose.yml -f deploy/docker/secure.yml up
# A one-shot `certs` step makes a CA (kept in the `certs` volume), one certificate per service
# role for the machine "compose" (common names role@compose#serial, the router's with DNS name
# `router`), each role's client config, and the router's config: TLS only, with the ACL generated
# from common/acl.py (only capture publishes frames and statuses, only the planner goals, only
# the experts serve RPCs, the recorder only reads). Every service then joins with its own role's
# certificate; nothing is served in plain TCP. `deploy/docker/check.sh` runs it with SECURE=1.
#
# Known gap: in `SECURE=1 deploy/docker/check.sh` the whole scan runs over TLS (every goal, frame,
# view, state and expert call gets through, the planner ends the scan), but the recorder receives
# none of the planner's recompositions and not its scan-done, so no outputs are written and the
# check fails; capture's frames do reach it. The same roles and ACL pass the loopback tests in
# tests/common/test_acl.py, including a recorder subscribed before the planner joins.

x-secure-service: &secure-service
  depends_on:
    router: { condition: service_healthy }
    prepare: { condition: service_completed_successfully }
    certs: { condition: service_completed_successfully }
  volumes:
    - cache:/cache
    - ${RECOMPOSE_OUT:-./out}:/out
    - certs:/certs:ro

services:
  certs:
    image: recompose:latest
    command:
      - sh
      - -c
      - >-
        set -e;
        [ -f /certs/ca.pem ] || recompose certs init --dir /certs;
        for role in capture fusion planner recorder segmentation perception retrieval; do
          recompose certs issue $$role --host compose --dir /certs --connect tls/router:7447 --tls-dir /certs/compose;
        done;
        recompose certs issue router --host compose --dns router --dir /certs --tls-dir /certs/compose;
        recompose certs acl --host compose --listen tls/0.0.0.0:7447 --dir /certs --tls-dir /certs/compose
    volumes:
      - certs:/certs

  router:
    command: ["recompose", "router"]
    environment:
      RECOMPOSE_ZENOH_CONFIG: /certs/compose/router.json5
    depends_on:
      certs: { condition: service_completed_successfully }
    volumes:
      - certs:/certs:ro

  capture:
    <<: *secure-service
    environment: { RECOMPOSE_ZENOH_CONFIG: /certs/compose/capture.json5, RECOMPOSE_CONNECT: tls/router:7447 }
  fusion:
    <<: *secure-service
    environment: { RECOMPOSE_ZENOH_CONFIG: /certs/compose/fusion.json5, RECOMPOSE_CONNECT: tls/router:7447 }
  segmentation:
    <<: *secure-service
    environment: { RECOMPOSE_ZENOH_CONFIG: /certs/compose/segmentation.json5, RECOMPOSE_CONNECT: tls/router:7447 }
  perception:
    <<: *secure-service
    environment: { RECOMPOSE_ZENOH_CONFIG: /certs/compose/perception.json5, RECOMPOSE_CONNECT: tls/router:7447 }
  retrieval:
    <<: *secure-service
    environment: { RECOMPOSE_ZENOH_CONFIG: /certs/compose/retrieval.json5, RECOMPOSE_CONNECT: tls/router:7447 }
  planner:
    <<: *secure-service
    environment: { RECOMPOSE_ZENOH_CONFIG: /certs/compose/planner.json5, RECOMPOSE_CONNECT: tls/router:7447 }
  recorder:
    <<: *secure-service
    environment: { RECOMPOSE_ZENOH_CONFIG: /certs/compose/recorder.json5, RECOMPOSE_CONNECT: tls/router:7447 }

volumes:
  certs:
