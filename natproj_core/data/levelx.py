"""inD / rounD recordings (the levelXdata CSV format): read with validation, write, canonicalise.

A recording is the triplet ``NN_tracks.csv``, ``NN_tracksMeta.csv``, ``NN_recordingMeta.csv``.
Every problem is a `RecordingError` naming the file, the row or column, and what is wrong; the
row is the line number in the CSV file (the header is line 1).
"""

from __future__ import annotations

import io
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pa_csv

from natproj_core.common.errors import InputError

TRACK_COLUMNS = (
    "recordingId", "trackId", "frame", "trackLifetime", "xCenter", "yCenter", "heading", "width",
    "length", "xVelocity", "yVelocity", "xAcceleration", "yAcceleration", "lonVelocity",
    "latVelocity", "lonAcceleration", "latAcceleration",
)
TRACK_META_COLUMNS = (
    "recordingId", "trackId", "initialFrame", "finalFrame", "numFrames", "width", "length", "class",
)
RECORDING_META_COLUMNS = (
    "recordingId", "locationId", "frameRate", "speedLimit", "weekday", "startTime", "duration",
    "numTracks", "numVehicles", "numVRUs", "latLocation", "lonLocation", "xUtmOrigin",
    "yUtmOrigin", "orthoPxToMeter",
)
_INT_COLUMNS = frozenset({
    "recordingId", "trackId", "frame", "trackLifetime", "initialFrame", "finalFrame", "numFrames",
    "locationId", "numTracks", "numVehicles", "numVRUs", "startTime",
})
_TEXT_COLUMNS = frozenset({"class", "weekday"})
FLOAT_DECIMALS = 5  # places written for every float column
INT32_MAX = 2**31 - 1

CLASSES = {
    "inD": frozenset({"car", "truck_bus", "pedestrian", "bicycle"}),
    "rounD": frozenset({"car", "van", "truck", "bus", "trailer", "motorcycle", "bicycle", "pedestrian"}),
}
VEHICLE_CLASSES = frozenset({"car", "truck_bus", "van", "truck", "bus", "motorcycle"})
VRU_CLASSES = frozenset({"pedestrian", "bicycle"})

_TRIPLET = re.compile(r"^(\d+)_tracks\.csv$")


class RecordingError(InputError):
    """A recording that breaks the inD/rounD format."""


@dataclass(frozen=True)
class Recording:
    recording_id: int
    tracks: pd.DataFrame
    tracks_meta: pd.DataFrame
    recording_meta: pd.DataFrame  # one row

    @property
    def frame_rate(self) -> float:
        return float(self.recording_meta["frameRate"].iloc[0])

    @property
    def location_id(self) -> int:
        return int(self.recording_meta["locationId"].iloc[0])


def triplet_paths(folder: str | Path, recording_id: int) -> tuple[Path, Path, Path]:
    folder = Path(folder)
    p = f"{recording_id:02d}_"
    return folder / f"{p}tracks.csv", folder / f"{p}tracksMeta.csv", folder / f"{p}recordingMeta.csv"


def find_recordings(folder: str | Path) -> list[int]:
    """Recording ids of every ``NN_tracks.csv`` in `folder`."""
    return sorted(int(m.group(1)) for f in os.listdir(folder) if (m := _TRIPLET.match(f)))


def read_recording(folder: str | Path, recording_id: int, dataset: str | None = None) -> Recording:
    """Read and validate one recording; `dataset` ("inD"/"rounD") narrows the class vocabulary."""
    tracks_path, meta_path, rec_path = triplet_paths(folder, recording_id)
    tracks = _read_csv(tracks_path, TRACK_COLUMNS)
    meta = _read_csv(meta_path, TRACK_META_COLUMNS)
    rec = _read_csv(rec_path, RECORDING_META_COLUMNS)
    if len(rec) != 1:
        raise RecordingError(f"{rec_path}: expected exactly one data row, found {len(rec)}")
    for path, df in ((tracks_path, tracks), (meta_path, meta), (rec_path, rec)):
        bad = df["recordingId"] != recording_id
        if bad.any():
            raise RecordingError(
                f"{path}: row {_line(df, bad)}: column 'recordingId' is "
                f"{df['recordingId'][bad].iloc[0]}, expected {recording_id} (from the file name)"
            )
    for column in ("frameRate", "speedLimit"):
        if not 0 < rec[column].iloc[0] < np.inf:
            raise RecordingError(f"{rec_path}: row 2: column '{column}' must be positive and finite")
    _check_tracks(tracks_path, tracks, meta_path, meta, dataset)
    return Recording(recording_id, tracks, meta, rec)


def write_recording(rec: Recording, folder: str | Path) -> None:
    """Write the triplet; each file appears whole (temporary file, then rename)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    frames = (
        (rec.tracks, TRACK_COLUMNS),
        (rec.tracks_meta, TRACK_META_COLUMNS),
        (rec.recording_meta, RECORDING_META_COLUMNS),
    )
    for path, (df, cols) in zip(triplet_paths(folder, rec.recording_id), frames):
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as f:
            f.write((",".join(cols) + "\n").encode())
            pa_csv.write_csv(_fixed_point(df.loc[:, list(cols)]), f, pa_csv.WriteOptions(include_header=False, quoting_style="none"))
        os.replace(tmp, path)


def _fixed_point(df: pd.DataFrame) -> pa.Table:
    """The table with its floats as decimals of FLOAT_DECIMALS places: pyarrow writes them as
    fixed-point numbers (as "%.5f" would, many times faster than pandas' formatter)."""
    columns = {}
    for name in df.columns:
        col = pa.array(df[name].to_numpy() if df[name].dtype != object else df[name].astype(str).to_numpy())
        if pa.types.is_floating(col.type):
            col = pc.round(col, FLOAT_DECIMALS).cast(pa.decimal128(18, FLOAT_DECIMALS), safe=False)
        columns[name] = col
    return pa.table(columns)


def to_canonical(rec: Recording, dataset: str) -> pd.DataFrame:
    """One row per (track, frame) in the TRACKS schema's columns."""
    t = rec.tracks
    classes = rec.tracks_meta.set_index("trackId")["class"]
    return pd.DataFrame({
        "dataset": dataset,
        "recording_id": rec.recording_id,
        "location_id": rec.location_id,
        "track_id": t["trackId"].to_numpy(),
        "frame": t["frame"].to_numpy(),
        "time": t["frame"].to_numpy() / rec.frame_rate,
        "agent_class": classes.reindex(t["trackId"]).to_numpy(),
        "x": t["xCenter"].to_numpy(),
        "y": t["yCenter"].to_numpy(),
        "heading": t["heading"].to_numpy(),
        "vx": t["xVelocity"].to_numpy(),
        "vy": t["yVelocity"].to_numpy(),
        "ax": t["xAcceleration"].to_numpy(),
        "ay": t["yAcceleration"].to_numpy(),
        "width": t["width"].to_numpy(),
        "length": t["length"].to_numpy(),
        "speed_limit": float(rec.recording_meta["speedLimit"].iloc[0]),
    })


# -- validation ------------------------------------------------------------------------------


def _line(df: pd.DataFrame, mask: pd.Series) -> int:
    """CSV line number of the first row where `mask` holds (header is line 1)."""
    return int(np.flatnonzero(mask.to_numpy())[0]) + 2


def _read_csv(path: Path, columns: tuple[str, ...]) -> pd.DataFrame:
    if not path.exists():
        raise RecordingError(f"{path}: file missing (a recording needs tracks, tracksMeta and recordingMeta)")
    typed = _read_typed(path, columns)
    if typed is not None:
        return typed
    try:
        text = path.read_text()
    except OSError as exc:  # a folder in its place, no permission, ...
        raise RecordingError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{path}: not a readable CSV file ({exc})") from exc
    try:
        df = pd.read_csv(io.StringIO(text), dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise RecordingError(f"{path}: not a readable CSV file ({exc})") from exc
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise RecordingError(f"{path}: missing column(s) {', '.join(missing)}")
    out = {}
    for col in columns:
        raw = df[col].str.strip()
        if col in _TEXT_COLUMNS:
            if (raw == "").any():
                raise RecordingError(f"{path}: row {_line(df, raw == '')}: column '{col}' is empty")
            out[col] = raw
            continue
        num = pd.to_numeric(raw, errors="coerce")
        bad = num.isna() & (raw.str.lower() != "nan")
        if bad.any():
            value = raw[bad].iloc[0]
            what = "is empty" if value == "" else f"has unparsable value {value!r}"
            raise RecordingError(f"{path}: row {_line(df, bad)}: column '{col}' {what}")
        infinite = np.isinf(num)
        if infinite.any():
            raise RecordingError(f"{path}: row {_line(df, infinite)}: column '{col}' is {raw[infinite].iloc[0]!r} "
                                 "(values must be finite)")
        if col in _INT_COLUMNS:
            frac = num.notna() & (num != np.round(num))
            if frac.any() or num.isna().any():
                mask = frac | num.isna()
                raise RecordingError(f"{path}: row {_line(df, mask)}: column '{col}' must be an integer, got {raw[mask].iloc[0]!r}")
            big = num.abs() > INT32_MAX
            if big.any():
                raise RecordingError(f"{path}: row {_line(df, big)}: column '{col}' is {raw[big].iloc[0]}, "
                                     f"beyond the 32-bit range of the format")
            num = num.astype(np.int64)
        out[col] = num
    extra = {c: df[c] for c in df.columns if c not in columns}
    return pd.DataFrame({**out, **extra})


def _read_typed(path: Path, columns: tuple[str, ...]) -> pd.DataFrame | None:
    """The file parsed by pyarrow with its column types, if every column is what it must be
    (numbers finite, integers whole and in range, text not empty); else None, and the careful
    reader finds the first bad value and names its row."""
    try:
        df = pd.read_csv(path, engine="pyarrow")
    except Exception:  # any parse failure: the careful reader says what is wrong
        return None
    if any(c not in df.columns for c in columns):
        return None
    out = {}
    for col in columns:
        v = df[col]
        if col in _TEXT_COLUMNS:
            if not pd.api.types.is_string_dtype(v) or v.isna().any():
                return None
            v = v.str.strip()
            if (v == "").any():
                return None
        elif v.dtype.kind not in "if" or v.isna().any() or not np.isfinite(v.to_numpy(dtype=float)).all():
            return None
        elif col in _INT_COLUMNS:
            if (v != np.round(v)).any() or (v.abs() > INT32_MAX).any():
                return None
            v = v.astype(np.int64)
        out[col] = v
    extra = {c: df[c].astype(str) for c in df.columns if c not in columns}
    return pd.DataFrame({**out, **extra})


def _check_tracks(tracks_path: Path, tracks: pd.DataFrame, meta_path: Path, meta: pd.DataFrame, dataset: str | None) -> None:
    for col in TRACK_COLUMNS:
        nan = tracks[col].isna()
        if nan.any():
            raise RecordingError(f"{tracks_path}: row {_line(tracks, nan)}: column '{col}' is NaN (values must be finite)")
    dup = tracks.duplicated(["trackId", "frame"])
    if dup.any():
        r = tracks[dup].iloc[0]
        raise RecordingError(f"{tracks_path}: row {_line(tracks, dup)}: duplicate (trackId, frame) = ({r.trackId}, {r.frame})")
    dup_meta = meta["trackId"].duplicated()
    if dup_meta.any():
        raise RecordingError(f"{meta_path}: row {_line(meta, dup_meta)}: trackId {meta['trackId'][dup_meta].iloc[0]} listed twice")
    vocab = CLASSES.get(dataset, CLASSES["inD"] | CLASSES["rounD"]) if dataset else CLASSES["inD"] | CLASSES["rounD"]
    bad_class = ~meta["class"].isin(vocab)
    if bad_class.any():
        raise RecordingError(
            f"{meta_path}: row {_line(meta, bad_class)}: column 'class' has unknown label "
            f"{meta['class'][bad_class].iloc[0]!r} (expected one of {', '.join(sorted(vocab))})"
        )
    m = meta.set_index("trackId")
    unknown = ~tracks["trackId"].isin(m.index)
    if unknown.any():
        raise RecordingError(f"{tracks_path}: row {_line(tracks, unknown)}: trackId {tracks['trackId'][unknown].iloc[0]} is not in {meta_path.name}")
    first = m["initialFrame"].reindex(tracks["trackId"]).to_numpy()
    last = m["finalFrame"].reindex(tracks["trackId"]).to_numpy()
    outside = pd.Series((tracks["frame"].to_numpy() < first) | (tracks["frame"].to_numpy() > last))
    if outside.any():
        r = tracks[outside.to_numpy()].iloc[0]
        raise RecordingError(
            f"{tracks_path}: row {_line(tracks, outside)}: frame {r.frame} of track {r.trackId} is outside "
            f"[initialFrame, finalFrame] = [{m.at[r.trackId, 'initialFrame']}, {m.at[r.trackId, 'finalFrame']}] of {meta_path.name}"
        )
    counts = tracks.groupby("trackId").size().reindex(m.index, fill_value=0)
    wrong = counts != m["numFrames"]
    if wrong.any():
        tid = wrong[wrong].index[0]
        raise RecordingError(
            f"{meta_path}: row {_line(meta, meta['trackId'] == tid)}: track {tid} has numFrames "
            f"{m.at[tid, 'numFrames']} but {tracks_path.name} has {counts[tid]} rows for it"
        )
