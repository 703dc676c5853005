# Logins and access control for docker-compose.yml (docs/safety.md), written by `rig compose --secure`.
# Make the credentials once: rig security init security
#   (without rig on the host: docker compose run --rm -v ./security:/app/security recorder security init security)
# then bring the rig up with them: docker compose -f docker-compose.yml -f compose.secure.yml up
# The router (zenohd) checks every session's user and password against security/users.txt and enforces the rules by
# role in security/router.json5; each rig process logs in as itself with security/credentials.json.
x-secure: &secure
  environment:
    - RIG_SECURITY=/security
  volumes:
    - ./security:/security:ro

services:
  zenoh:
    command: ["-c", "/security/router.json5"]
    volumes:
      - ./security:/security:ro
  recorder: *secure
  sim-controller-human-driver: *secure
