# The compose stack over mutual TLS with the least-privilege access-control list:
#   docker compose -f docker-compose.yml -f deploy/docker/secure.yml up
# A one-shot `certs` step makes a CA (kept in the `certs` volume), one certificate per service
# role for the machine "compose" (common names role@compose#serial, the router's with DNS name
# `router`), each role's client config, and the router's config: TLS only, with the ACL generated
# from common/acl.py (only capture publishes frames and statuses, only the planner goals, only
# the experts serve RPCs, the recorder only reads). Every service then joins with its own role's
# certificate; nothing is served in plain TCP. `deploy/docker/check.sh` runs it with SECURE=1.
#
# `SECURE=1 deploy/docker/check.sh` passes: the whole scan runs over TLS with the ACL, and the
# recorder gets every topic it gets in plain TCP (each recomposition, the scan's end) and writes
# the outputs. Room 0 at 01d3f16, 2 + 2 expert workers, 2 CPU cores shared with another job:
# 121 s of scanning, CA 0.308, PA 0.154, 9 objects for 13, the very figures of the plain stack
# and of `recompose demo --seed 0`. (Before b943230 the planner's recompositions and scan-done
# never left it: common/acl.py readers_of.) The same roles and ACL are tested on loopback in
# tests/common/test_acl.py.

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
