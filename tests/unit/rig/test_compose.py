"""docker-compose.yml runs the launcher's services with the launcher's commands; the image's entrypoint exists."""
import re
import shlex

import yaml

from rig import launcher
from tests.conftest import ROOT


def _interpolate(text: str) -> str:
    """${VAR:-default} -> default (the variables unset), the only form the compose file uses."""
    import re
    return re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", text)


import pytest


@pytest.mark.parametrize("placement, path", [("fastloop", "docker-compose.yml"), ("split", "compose.split.yml")])
def test_compose_services_match_the_launchers_plan(placement, path):
    from rig.scenario import load
    compose = yaml.safe_load((ROOT / path).read_text())
    services = compose["services"]
    assert "zenoh" in services and services["zenoh"]["image"].startswith("eclipse/zenoh")
    plan = [(n, b) for n, b in launcher.plan(load(ROOT / "scenarios/wrist_point_to_point.toml"), placement=placement)
            if n != "router"]
    assert set(services) - {"zenoh"} == {launcher.compose_service_name(n) for n, _ in plan}
    for name, batch_s in plan:
        cmd = services[launcher.compose_service_name(name)]["command"]
        argv = shlex.split(cmd) if isinstance(cmd, str) else list(cmd)
        argv = [_interpolate(a) for a in argv]   # as compose does with the variables unset
        want = launcher.service_argv(name, "scenarios/wrist_point_to_point.toml", "zero_force", "logs/compose.mcap",
                                     zenoh="tcp/zenoh:7447", can_channel="canbus:29536",
                                     listen="0.0.0.0:29536" if name == "canbus" else None, batch_s=batch_s,
                                     program=())  # the image's ENTRYPOINT is `rig`
        assert argv == want, name
    if placement == "fastloop":   # the default placement holds the 1 kHz loop in one process, no CAN hub
        assert "sim,controller,human,driver" in dict(plan) and "canbus" not in dict(plan)


@pytest.mark.parametrize("path, placement, secure", [("docker-compose.yml", "fastloop", False),
                                                    ("compose.split.yml", "split", False),
                                                    ("compose.secure.yml", "fastloop", True)])
def test_the_shipped_compose_files_are_what_rig_compose_writes(path, placement, secure):
    from rig.compose import compose_text, secure_text
    want = secure_text(placement) if secure else compose_text(placement)
    assert (ROOT / path).read_text() == want, f"{path} differs: rig compose --placement {placement} --out {path}"


def test_rig_compose_writes_any_placement_with_the_launchers_processes_and_commands(tmp_path):
    from rig.cli import main
    from rig.compose import secure_text
    from rig.scenario import load
    out = tmp_path / "pair.yml"
    assert main(["compose", "--placement", "sim,driver/controller", "--out", str(out)]) == 0
    services = yaml.safe_load(out.read_text())["services"]
    plan = launcher.plan(load(ROOT / "scenarios/wrist_point_to_point.toml"), placement="sim,driver/controller")
    assert [n for n, _ in plan] == ["router", "recorder", "controller", "human", "sim,driver"]   # the bus in sim+driver
    assert list(services) == ["zenoh", "recorder", "controller", "human", "sim-driver"]
    assert services["sim-driver"]["depends_on"] == ["zenoh", "recorder", "controller", "human"]
    assert services["sim-driver"]["command"][:2] == ["service", "sim,driver"]
    assert "--batch" not in services["sim-driver"]["command"]   # the controller outside needs every message at once
    secure = yaml.safe_load(secure_text("sim,driver/controller"))["services"]
    assert set(secure) == set(services)


def test_dockerfile_copies_every_package_and_installs_it_plainly():
    from tests.unit.test_layers import LAYERS
    text = (ROOT / "Dockerfile").read_text()
    copied = {line.split()[1] for line in text.splitlines() if line.startswith("COPY ")}
    assert set(LAYERS) <= copied, f"packages the image lacks: {set(LAYERS) - copied}"
    assert re.search(r'pip install --no-cache-dir "?\.(\[[a-z,]+\])?"?', text) and " -e " not in text   # not editable: the package data must be in the wheel


def test_dockerfile_entrypoint_exists():
    text = (ROOT / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["rig"]' in text
    import tomllib
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["rig"] == "rig.cli:main"
    from rig.cli import main
    assert callable(main)


def test_the_secure_override_logs_every_service_in_and_gives_the_router_its_rules():
    from rig import security
    base = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]
    over = yaml.safe_load((ROOT / "compose.secure.yml").read_text())["services"]
    assert set(over) == set(base)   # every process of the default placement, the router included
    mount = f"./security:{security.CONTAINER_DIR}:ro"
    assert over["zenoh"]["command"] == ["-c", f"{security.CONTAINER_DIR}/{security.ROUTER_CONFIG}"]
    for name, svc in over.items():
        assert mount in svc["volumes"], name
        if name != "zenoh":
            assert f"RIG_SECURITY={security.CONTAINER_DIR}" in svc["environment"], name
