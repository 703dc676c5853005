"""docker compose files of a placement (rig/placement.py), written from the launcher's own plan and command lines
(rig/launcher.py `plan`, `service_argv`): `rig compose --placement P`. The shipped docker-compose.yml (fastloop),
compose.split.yml (split) and compose.secure.yml (logins for docker-compose.yml) are its output, and
tests/unit/rig/test_compose.py holds them to it.
"""
from __future__ import annotations

import json

from rig.launcher import compose_service_name, plan, service_argv
from rig.placement import PLACEMENTS
from rig.scenario import DEFAULT_SCENARIO, load
from rig.security import CONTAINER_DIR as SECURITY_DIR, ROUTER_CONFIG

ZENOH_IMAGE = "eclipse/zenoh:1.10.2"
SCENARIO = "${RIG_SCENARIO:-scenarios/wrist_point_to_point.toml}"   # relative to the image's /app
LAW = "${RIG_LAW:-zero_force}"
LOG = "logs/compose.mcap"
ZENOH = "tcp/zenoh:7447"
CAN_PORT = 29536

HEADERS = {
    "fastloop": """\
# The real-time executor's processes in the fast-loop placement (rig/placement.py), the commands of rig/launcher.py
# `plan`, written by `rig compose` (tests/unit/rig/test_compose.py checks it): sim, controller, driver and the human
# emulator in one process, the recorder beside it on batched messages. One process per component: docker compose
# -f compose.split.yml up; another placement: rig compose --placement 'sim,driver/controller' > my.yml.
# `docker compose up` brings up the Nancy wrist rig with zero-force regulation; logs land in ./logs. Another
# scenario and law: RIG_SCENARIO=scenarios/arm_ch6_zero_force.toml RIG_LAW=zero_force_p2p docker compose up
# (an arm scenario's human emulator has nothing to do: its limb is physics in sim).
# For a real CAN bus: remove sim from the fast-loop command and point [bus] at socketcan/can0 with network_mode: host.
""",
    "split": """\
# The real-time executor with one process per component and the virtual CAN hub between sim and driver (the
# `split` placement of rig/placement.py; the commands of rig/launcher.py `plan`, written by `rig compose --placement
# split`, checked by tests/unit/rig/test_compose.py): docker compose -f compose.split.yml up. The placement for
# components across containers or hosts; on a small host every message and frame crossing a socket costs more than
# the 1 kHz loop has (`./run bench`).
""",
}

SECURE_HEADER = """\
# Logins and access control for {file} (docs/safety.md), written by `rig compose{option} --secure`.
# Make the credentials once: rig security init security{users}
#   (without rig on the host: docker compose run --rm -v ./security:/app/security recorder security init security{users})
# then bring the rig up with them: docker compose -f {file} -f {name} up
# The router (zenohd) checks every session's user and password against security/users.txt and enforces the rules by
# role in security/router.json5; each rig process logs in as itself with security/credentials.json.
"""
FILES = {"fastloop": ("docker-compose.yml", "compose.secure.yml"), "split": ("compose.split.yml", "SECURE_FILE")}


def _q(values) -> str:
    return json.dumps(list(values))


def _processes(placement: str) -> list[tuple[str, float]]:
    """The plan's processes but the router (the zenoh image runs it): the wrist scenario's full set of components."""
    return [(n, b) for n, b in plan(load(DEFAULT_SCENARIO), placement=placement) if n != "router"]


def compose_text(placement: str = "fastloop") -> str:
    """The compose file that starts the placement's processes, each with the launcher's command line."""
    header = HEADERS.get(placement) or (
        f"# The real-time executor's processes in the placement {placement!r} (rig/placement.py), the commands of\n"
        f"# rig/launcher.py `plan`, written by `rig compose --placement '{placement}'`: docker compose -f FILE up.\n")
    out = [header.rstrip("\n"), "x-rig: &rig", "  build: .", "  image: nancy-rig:latest", "  volumes:",
           "    - ./logs:/app/logs", "  environment:",
           "    - RIG_RT_PRIORITY=${RIG_RT_PRIORITY:-}   # e.g. RIG_RT_PRIORITY=10 docker compose up: SCHED_FIFO processes",
           "  cap_add: [SYS_NICE]", "", "services:", "  zenoh:", f"    image: {ZENOH_IMAGE}",
           f"    command: {_q(['--no-multicast-scouting', '--listen', 'tcp/0.0.0.0:7447'])}"]
    started = ["zenoh"]
    for name, batch_s in _processes(placement):
        service = compose_service_name(name)
        argv = service_argv(name, SCENARIO, LAW, LOG, zenoh=ZENOH, can_channel=f"canbus:{CAN_PORT}",
                            listen=f"0.0.0.0:{CAN_PORT}" if name == "canbus" else None, batch_s=batch_s, program=())
        out.append(f"  {service}:")
        out += ["    build: .", "    image: nancy-rig:latest"] if name == "canbus" else ["    <<: *rig"]
        out += [f"    depends_on: [{', '.join(started)}]", f"    command: {_q(argv)}"]
        started.append(service)
    return "\n".join(out) + "\n"


def secure_text(placement: str = "fastloop") -> str:
    """The override that mounts the credentials into every service of `compose_text(placement)` and gives the
    router its rules."""
    file, name = FILES.get(placement, ("FILE", "SECURE_FILE"))
    option = "" if placement == "fastloop" else f" --placement '{placement}'"
    users = "" if placement in PLACEMENTS else f" --placement '{placement}'"
    out = [SECURE_HEADER.format(file=file, name=name, option=option, users=users).rstrip("\n"),
           "x-secure: &secure", "  environment:", f"    - RIG_SECURITY={SECURITY_DIR}", "  volumes:",
           f"    - ./security:{SECURITY_DIR}:ro", "", "services:", "  zenoh:",
           f"    command: {_q(['-c', f'{SECURITY_DIR}/{ROUTER_CONFIG}'])}", "    volumes:",
           f"      - ./security:{SECURITY_DIR}:ro"]
    out += [f"  {compose_service_name(n)}: *secure" for n, _ in _processes(placement)]
    return "\n".join(out) + "\n"
