"""Shared fixtures: small recordings made by the simulator, never files of unknown origin."""

from __future__ import annotations

from pathlib import Path

import pytest

from natproj_core.lanelet import load_map
from natproj_core.levelx import Recording, write_recording
from natproj_core.simulate import SimConfig, simulate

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
