"""Stage `simulate`: the default data, digital-twin recordings on the shipped maps."""

from __future__ import annotations

from pathlib import Path

from natproj_core.lanelet import load_map
from natproj_core.levelx import Recording, to_canonical, write_recording
from natproj_core.simulate import SimConfig, simulate
from pipelines import layout
from pipelines.config import Params, SimRecording
from pipelines.logs import lane_lines, stage_log

LOG_EVERY = 25  # frames between logged positions: one per second at 25 Hz


def simulate_one(sim: SimRecording, out_dir: Path) -> Recording:
    rec = simulate(
        load_map(sim.map), sim.recording_id, sim.dataset, sim.location_id,
        SimConfig(duration=sim.duration, arrivals_per_minute=sim.arrivals_per_minute), seed=sim.seed,
    )
    write_recording(rec, out_dir)
    return rec


def run(params: Params) -> None:
    for sim in params.simulations:
        rec = simulate_one(sim, layout.RAW / sim.dataset)
        print(f"simulate: {sim.dataset} {sim.recording_id:02d} on {Path(sim.map).stem}: {len(rec.tracks_meta)} tracks")
        key = f"{sim.dataset}-{sim.recording_id:02d}"
        with stage_log(params, "simulate", key, dataset=sim.dataset, recording_id=sim.recording_id,
                       location_id=sim.location_id, map=sim.map) as log:
            log.log_map(lane_lines(sim.map))
            log.log_tracks(to_canonical(rec, sim.dataset), every=LOG_EVERY)
