"""The zenoh users of a placement and the roles their names carry (rig/security.py): a process of any grouping
logs in as itself and may put exactly its components' topics."""
import json

from core import topics
from rig import security

RIG = "wrist"


def _puts(acl: dict, user: str) -> set[str]:
    subject = next(s["id"] for s in acl["subjects"] if s["usernames"] == [user])
    rules = next(p["rules"] for p in acl["policies"] if p["subjects"] == [subject])
    return {k for r in acl["rules"] if r["id"] in rules and r["messages"] == ["put"] and r["flows"] == ["ingress"]
            for k in r["key_exprs"]}


def test_every_named_user_carries_its_roles_in_its_name():
    users = security.roles()
    assert {"sim+controller+human+driver", "sim+controller+driver", "driver", "controller+driver", "canbus",
            "monitor"} <= set(users)
    for user, comps in users.items():
        assert security.role_of(user) == comps, user
    assert security.role_of("router") is None and security.role_of("sim+ati") is None
    assert security.role_of("sim+sim") is None and security.role_of("") is None


def test_a_grouping_gets_its_users_and_the_router_their_rules(tmp_path):
    d = tmp_path / "security"
    security.generate(d, RIG, placements=["sim,driver/controller,human"])
    users = json.loads((d / security.CREDENTIALS).read_text())["users"]
    assert {"sim+driver", "controller+human"} <= set(users)
    state = topics.key(RIG, topics.JOINT_STATE, joint="*")
    command = topics.key(RIG, topics.COMMAND, joint="*")
    for acl in (security.router(d, RIG).acl, json.loads((d / security.ROUTER_CONFIG).read_text())["access_control"]):
        assert state in _puts(acl, "sim+driver") and command not in _puts(acl, "sim+driver")
        assert command in _puts(acl, "controller+human") and state not in _puts(acl, "controller+human")
        assert topics.key(RIG, topics.HUMAN_INTENT) in _puts(acl, "controller+human")
    # without the grouping its processes have no login
    other = tmp_path / "other"
    security.generate(other, RIG)
    assert "sim+driver" not in json.loads((other / security.CREDENTIALS).read_text())["users"]
