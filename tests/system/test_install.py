"""A plain, non-editable install holds everything the project needs: the wheel carries the MJCF plants, the EDS
and the shipped scenarios, builds without warnings, and the installed `rig` runs an arm scenario and the quickest
benchmark from a directory that is not the repository."""
from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

from tests.conftest import ROOT


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The project's wheel installed into a fresh venv; its dependencies come from this interpreter's
    site-packages through a .pth file (not the editable install, whose finder lives in a .pth of its own)."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"   # pip builds in the source tree: build it from a copy, leaving the checkout as it is
    shutil.copytree(ROOT, src, symlinks=True, ignore=shutil.ignore_patterns(
        ".venv", ".git", "logs", "figures", "build", "*.egg-info", "__pycache__", ".pytest_cache"))
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(tmp / "wheel"), str(src)],
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr[-2000:]
    (wheel,) = (tmp / "wheel").glob("nancy_rig-*.whl")
    env = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env)
    site = next(env.glob("lib/python3*/site-packages"))
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    deps = Path(sysconfig.get_paths()["purelib"])
    lines = [str(deps)]
    for pth in sorted(deps.glob("*.pth")):   # the dependencies' own .pth hooks (pinocchio's cmeel), not ours
        if not pth.name.startswith("__editable__"):
            lines += [ln if ln.startswith("import") else str(deps / ln) for ln in pth.read_text().splitlines() if ln.strip()]
    (site / "deps.pth").write_text("\n".join(lines) + "\n")
    return {"python": env / "bin" / "python", "wheel": wheel, "build_log": build.stdout + build.stderr,
            "cwd": tmp}


def test_the_wheel_holds_the_package_data_and_builds_cleanly(installed):
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    for must in ("plants/models/wrist.xml", "plants/models/puma560.xml", "plants/models/planar2_ch3.xml",
                 "devices/epos2_70_10.eds", "rig/scenarios/wrist_point_to_point.toml", "rig/bench.py"):
        assert must in names, must
    assert not any(n.startswith("tests/") for n in names)
    log = installed["build_log"].lower()
    assert "warning" not in log and "deprecat" not in log, installed["build_log"][-3000:]


def _rig(installed, *args, timeout=300):
    code = "import sys; from rig.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([str(installed["python"]), "-c", code, *args], capture_output=True, text=True,
                          cwd=installed["cwd"], timeout=timeout)


def test_the_installed_rig_runs_an_arm_scenario_and_the_quickest_benchmark(installed):
    where = subprocess.run([str(installed["python"]), "-c", "import plants, rig; print(plants.__file__, rig.__file__)"],
                           capture_output=True, text=True, cwd=installed["cwd"], check=True).stdout
    assert str(ROOT) not in where and "site-packages" in where   # the installed copy, not the repository
    run = _rig(installed, "run", "arm_ch6_zero_force", "--quiet", "--no-plot", "--out", "logs")
    assert run.returncode == 0, run.stderr[-2000:]
    assert "arm case ch6-p2p-rig" in run.stdout and "trial" in run.stdout
    assert list((installed["cwd"] / "logs").glob("arm_ch6_zero_force-*.mcap"))
    bench = _rig(installed, "bench", "--quick", "--only", "deterministic")
    assert bench.returncode == 0, bench.stderr[-2000:]
    speed = float(bench.stdout.split("deterministic executor: ")[1].split(" x")[0])
    assert speed > 0.1
