"""Finding recordings in a raw folder and turning them into one canonical tracks table."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd

from natproj_core.data.levelx import CLASSES, RecordingError, find_recordings, read_recording, to_canonical

DATASET_FOLDER = re.compile(r"^(ind|round)(-dataset(-v[\d.]+)?)?$", re.IGNORECASE)


def dataset_of(folder: Path) -> str | None:
    """inD or rounD from the datasets' own folder names: ``inD/``, ``rounD/``, or their release
    folders such as ``rounD-dataset-v1.0/data``; None otherwise (``indigo/incoming`` says
    nothing), and the recording's classes decide."""
    folder = folder.resolve()
    names = [folder.name] + ([folder.parent.name] if folder.name == "data" else [])
    for name in names:
        m = DATASET_FOLDER.match(name)
        if m:
            return "rounD" if m.group(1).lower() == "round" else "inD"
    return None


def discover(raw: str | Path, dataset: str | None = None) -> list[tuple[str, Path, int]]:
    """(dataset, folder, recording id) of every triplet in `raw`, its subfolders and their data/."""
    raw = Path(raw)
    if not raw.is_dir():
        raise FileNotFoundError(f"{raw}: not a folder")
    folders = [raw] + sorted(p for p in raw.iterdir() if p.is_dir() and not p.name.startswith("."))
    folders += [p / "data" for p in folders[1:] if (p / "data").is_dir()]
    found = []
    for folder in folders:
        ids = find_recordings(folder)
        if not ids:
            continue
        ds = dataset or dataset_of(folder) or _dataset_by_classes(folder, ids[0])
        found += [(ds, folder, i) for i in ids]
    seen: dict[tuple[str, int], Path] = {}
    for ds, folder, rid in found:
        if (ds, rid) in seen:
            raise RecordingError(f"{ds} recording {rid:02d} is there twice: in {seen[(ds, rid)]} and in {folder}; "
                                 "keep one copy")
        seen[(ds, rid)] = folder
    return found


def ingest(raw: str | Path, dataset: str | None = None) -> pd.DataFrame:
    """Read and validate every recording under `raw`; raises RecordingError on the first bad one."""
    found = discover(raw, dataset)
    if not found:
        raise FileNotFoundError(f"{raw}: no recordings (NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv)")
    frames = [to_canonical(read_recording(folder, rid, ds), ds) for ds, folder, rid in found]
    return pd.concat(frames, ignore_index=True)


def _dataset_by_classes(folder: Path, recording_id: int) -> str:
    try:
        labels = set(pd.read_csv(folder / f"{recording_id:02d}_tracksMeta.csv", usecols=["class"])["class"])
    except (ValueError, OSError, pd.errors.ParserError):
        return "inD"  # unreadable: read_recording will say exactly why
    return "rounD" if labels - CLASSES["inD"] else "inD"
