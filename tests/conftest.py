"""Shared fixtures: small recordings made by the simulator, never files of unknown origin."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.dont_write_bytecode = True  # the tests write nothing into the repository (no __pycache__ there)

import pytest  # noqa: E402
import yaml  # noqa: E402
from hypothesis import settings  # noqa: E402
from hypothesis.configuration import set_hypothesis_home_dir  # noqa: E402

from natproj_core.data.lanelet import load_map  # noqa: E402
from natproj_core.data.levelx import Recording, write_recording  # noqa: E402
from natproj_core.twin.simulate import SimConfig, simulate  # noqa: E402

# Hypothesis keeps no example database and its caches outside the repository (by default both
# go to .hypothesis/ there): each run draws afresh, and a failure prints the example that broke.
set_hypothesis_home_dir(Path(tempfile.gettempdir()) / "natproj-hypothesis")
settings.register_profile("natproj", database=None)
settings.load_profile("natproj")

ROOT = Path(__file__).resolve().parents[1]
MAPS = ROOT / "maps"
MAP_FILES = sorted(MAPS.glob("*.xml"))


@pytest.fixture(scope="session")
def frankenburg():
    return load_map(MAPS / "DEU_AachenFrankenburg-1.xml")


@pytest.fixture(scope="session")
def small_recording(frankenburg) -> Recording:
    return simulate(frankenburg, 7, "inD", 2, SimConfig(duration=60.0, parked=2), seed=3)


@pytest.fixture
def recording_dir(tmp_path, small_recording) -> Path:
    folder = tmp_path / "raw"
    write_recording(small_recording, folder)
    return folder


def pytest_collection_modifyitems(items):
    """Every test on the session's pipeline run goes to one worker, which builds `project` once."""
    for item in items:
        if "project" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("project"))


FAST_GRID = {"frame_skips": [4, 8]}  # the full grid's frame skip 1 belongs to the benchmark


def copy_env(work, **extra) -> dict[str, str]:
    """The environment of a command run in the scratch copy `work`: this venv's commands first,
    and the copy's code before the checkout's editable install (PYTHONPATH comes first)."""
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
            "PYTHONPATH": str(work), **extra}


def dvc(work, *args):
    """`dvc` in the scratch copy `work`: its stages run the copy's code."""
    env = copy_env(work)
    out = subprocess.run(["dvc", *args], cwd=work, env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout + out.stderr


@pytest.fixture(scope="session")
def project(tmp_path_factory):
    """The whole pipeline by `dvc repro`, in a scratch git repository holding a copy of the project."""
    work = tmp_path_factory.mktemp("project")
    for name in ("maps", "natproj_core", "pipelines", "schemas"):
        shutil.copytree(ROOT / name, work / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "dvc.yaml", work)
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["project"]["time_limit"] = 10.0
    params["project"]["grid"]["roundabout"].update(FAST_GRID)
    params["project"]["grid"]["stop_sign"]["steps"] = 100  # short of the line: its search belongs to the benchmark
    params["closed_loop"]["steps"] = 25  # the first 2 s of the loop: every reference, a test's time
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    subprocess.run(["git", "init", "-q"], cwd=work, check=True)
    dvc(work, "init", "-q")
    dvc(work, "config", "core.analytics", "false")
    log = dvc(work, "repro")
    assert "Running stage 'report'" in log
    yield work
