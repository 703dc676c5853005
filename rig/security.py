"""Zenoh security of a rig: one user per process with a generated password, and access-control rules by role, so
that only the process hosting the controller can put a command, only the driver's a joint state or a wrench, and a
recorder, a viewer or the launcher's monitor only subscribe (docs/safety.md).

`generate(dir, rig_id)` writes the credentials (`rig security init`); `session(dir, user, rig_id)` is one process's
zenoh login, `router(dir, rig_id)` the router's (the users' file and the rules). Every process of every placement
(rig/placement.py) has its user, named as the process ("sim+controller+human+driver"); the rules give each user the
topics of the components it hosts (ROLE_TOPICS), its batch key and its liveliness token; everyone may subscribe.
"""
from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

from core import topics
from core.transport import Security
from rig.placement import COMPONENTS, HARDWARE_COMPONENTS, PLACEMENTS, RealtimeConfig, processes

# what each component publishes besides its events and its process's executor stats (core/topics.py)
ROLE_TOPICS = {
    "sim": (topics.TRUTH, topics.ARM_TRUTH, topics.TRIAL, topics.CLOCK, topics.HUMAN_FEEL),
    "controller": (topics.COMMAND, topics.CONTROLLER_STATE, topics.ARM_CONTROLLER, topics.TRIAL, topics.FT_BIAS),
    "driver": (topics.JOINT_STATE, topics.WRENCH, topics.DRIVER_STATUS, topics.CAN_FRAMES),
    "human": (topics.HUMAN_INTENT,),
    "recorder": (),
    "canbus": (topics.CAN_STATS,),
    "operator": (topics.ACKNOWLEDGE, topics.FT_BIAS),   # rig acknowledge, an F/T bias by hand
    "viewer": (),                                        # rig viewer
    "monitor": (),                                       # the launcher's and the bench's watch on a run
}
EVERYONE = (topics.EVENTS, topics.EXECUTOR)
CREDENTIALS = "credentials.json"
USERS_FILE = "users.txt"
ROUTER_CONFIG = "router.json5"
CONTAINER_DIR = "/security"     # where compose.secure.yml mounts the directory


class SecurityError(ValueError):
    """Credentials that are missing, unreadable or for another rig."""


def user_of(process: str) -> str:
    """The zenoh user of a process ('sim,controller,driver' as `rig service` names it -> 'sim+controller+driver')."""
    return "+".join(n for n in process.split(",") if n)


def roles(placements=()) -> dict[str, tuple[str, ...]]:
    """Every user a rig may need -> the roles (components) it holds: each process of each named placement and of
    `placements` (groups as rig/placement.py writes them), for the simulated and the hardware set of components,
    the CAN hub, and the operator, viewer and monitor tools."""
    out = {}
    for comps in (COMPONENTS, HARDWARE_COMPONENTS, tuple(c for c in COMPONENTS if c != "human")):
        for placement in (*PLACEMENTS, *placements):
            for p in processes(comps, RealtimeConfig(), placement):
                out[p.name] = p.components
    for tool in ("canbus", "operator", "viewer", "monitor"):
        out[tool] = (tool,)
    return out


def role_of(user: str) -> tuple[str, ...] | None:
    """The roles a user name holds ("sim+driver" -> ("sim", "driver"); a tool its own), None for no rig user."""
    if user in ROLE_TOPICS and user not in COMPONENTS:
        return (user,)
    parts = tuple(user.split("+"))
    return parts if parts and all(p in COMPONENTS for p in parts) and len(set(parts)) == len(parts) else None


def _keys(rig_id: str, ts) -> list[str]:
    root = f"{topics.ROOT}/{rig_id}/"
    out = []
    for t in ts:
        k = root + "/".join("*" if part.startswith("{") else part for part in t.suffix.split("/"))
        if k not in out:
            out.append(k)
    return out


def acl(rig_id: str, users: dict[str, tuple[str, ...]]) -> dict:
    """The router's access_control section: deny by default; everyone subscribes to the rig's keys and its batches;
    each user puts only its roles' topics, its events and stats, its batch, and declares only its liveliness token."""
    root = f"{topics.ROOT}/{rig_id}"
    everything = [f"{root}/**", topics.batches(rig_id)]
    rules = [
        {"id": "subscribe", "permission": "allow", "flows": ["ingress", "egress"], "messages": ["declare_subscriber"],
         "key_exprs": everything},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": ["put"], "key_exprs": everything},
        # who is there: everyone may watch the liveliness tokens (the driver watches the controller's process)
        {"id": "watch-alive", "permission": "allow", "flows": ["ingress"], "messages": ["declare_liveliness_subscriber"],
         "key_exprs": [f"{root}/alive/*"]},
        {"id": "see-alive", "permission": "allow", "flows": ["egress"], "messages": ["liveliness_token"],
         "key_exprs": [f"{root}/alive/*"]},
    ]
    subjects, policies = [], []
    for n, (user, comps) in enumerate(sorted(users.items())):
        own = [t for c in comps for t in ROLE_TOPICS[c]] + list(EVERYONE)
        rules.append({"id": f"put-{n}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": _keys(rig_id, own) + [topics.batch_key(rig_id, user)]})
        rules.append({"id": f"alive-{n}", "permission": "allow", "flows": ["ingress"], "messages": ["liveliness_token"],
                      "key_exprs": [f"{root}/alive/{user}"]})
        subjects.append({"id": f"user-{n}", "usernames": [user]})
        policies.append({"rules": ["subscribe", "deliver", "watch-alive", "see-alive", f"put-{n}", f"alive-{n}"],
                         "subjects": [f"user-{n}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def generate(directory: Path | str, rig_id: str, listen: str = "tcp/0.0.0.0:7447", placements=()) -> dict[str, str]:
    """New credentials in `directory` (created, mode 0700; files 0600): credentials.json (rig id, user -> password),
    users.txt (the router's dictionary) and router.json5 (a zenohd configuration for compose, the users' file at
    /security), with a user for each process of the named placements and of `placements`. Existing credentials
    are refused: delete them to make new ones. Returns user -> password."""
    d = Path(directory)
    if (d / CREDENTIALS).exists():
        raise SecurityError(f"{d / CREDENTIALS} exists: delete the directory's credentials to make new ones")
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    users = roles(placements)
    passwords = {u: secrets.token_urlsafe(24) for u in ["router", *users]}

    def write(name: str, text: str):
        fd = os.open(d / name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(text)
    write(CREDENTIALS, json.dumps({"rig_id": rig_id, "users": passwords}, indent=1) + "\n")
    write(USERS_FILE, "".join(f"{u}:{pw}\n" for u, pw in passwords.items() if u != "router"))
    conf = {"mode": "router", "listen": {"endpoints": [listen]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": "router", "password": passwords["router"],
                                              "dictionary_file": f"{CONTAINER_DIR}/{USERS_FILE}"}}},
            "access_control": acl(rig_id, users)}
    write(ROUTER_CONFIG, json.dumps(conf, indent=1) + "\n")
    return passwords


def _credentials(directory: Path | str, rig_id: str) -> dict:
    path = Path(directory) / CREDENTIALS
    try:
        creds = json.loads(path.read_text())
        users = creds["users"]
    except FileNotFoundError:
        raise SecurityError(f"no zenoh credentials at {path} (make them: rig security init {directory})") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SecurityError(f"{path}: unreadable credentials ({exc})") from None
    if creds.get("rig_id") != rig_id:
        raise SecurityError(f"{path} holds credentials for rig {creds.get('rig_id')!r}, not {rig_id!r}")
    return users


def session(directory: Path | str, user: str, rig_id: str) -> Security:
    """The zenoh login of one process or tool."""
    users = _credentials(directory, rig_id)
    if user not in users:
        raise SecurityError(f"{Path(directory) / CREDENTIALS} has no user {user!r} (users: {', '.join(sorted(users))})")
    return Security(user=user, password=users[user])


def router(directory: Path | str, rig_id: str) -> Security:
    """The router's: its login, the users' file it checks every session against, the access-control rules."""
    users = _credentials(directory, rig_id)
    return Security(user="router", password=users["router"], users_file=str(Path(directory) / USERS_FILE),
                    acl=acl(rig_id, {u: r for u in users if (r := role_of(u)) is not None}))
