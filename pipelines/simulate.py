"""Stage `simulate`: the default data, digital-twin recordings on the shipped maps."""

from __future__ import annotations

from pathlib import Path

from natproj_core.lanelet import load_map
from natproj_core.levelx import write_recording
from natproj_core.simulate import SimConfig, simulate
from pipelines import layout
from pipelines.config import Params, SimRecording


def simulate_one(sim: SimRecording, out_dir: Path) -> int:
    rec = simulate(
        load_map(sim.map), sim.recording_id, sim.dataset, sim.location_id,
        SimConfig(duration=sim.duration, arrivals_per_minute=sim.arrivals_per_minute), seed=sim.seed,
    )
    write_recording(rec, out_dir)
    return len(rec.tracks_meta)


def run(params: Params) -> None:
    for sim in params.simulations:
        n = simulate_one(sim, layout.RAW / sim.dataset)
        print(f"simulate: {sim.dataset} {sim.recording_id:02d} on {Path(sim.map).stem}: {n} tracks")
