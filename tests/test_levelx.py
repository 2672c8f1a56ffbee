"""inD/rounD reader and writer: round trip, and a clear error for every kind of bad input."""

from __future__ import annotations

import pandas as pd
import pytest

from natproj_core.data.levelx import RecordingError, find_recordings, read_recording, to_canonical
from pipelines.cli import main


def test_round_trip(recording_dir, small_recording):
    assert find_recordings(recording_dir) == [7]
    rec = read_recording(recording_dir, 7, "inD")
    assert rec.frame_rate == 25.0 and rec.location_id == 2
    pd.testing.assert_frame_equal(rec.tracks_meta, small_recording.tracks_meta, check_dtype=False)
    assert rec.tracks[["xCenter", "yCenter"]].sub(small_recording.tracks[["xCenter", "yCenter"]]).abs().max().max() < 1e-5
    canon = to_canonical(rec, "inD")
    assert set(canon["agent_class"]) <= {"car", "truck_bus", "pedestrian", "bicycle"}
    assert (canon["time"] * 25).round().astype(int).eq(canon["frame"]).all()


def _edit(folder, name, edit):
    path = folder / f"07_{name}.csv"
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    df = edit(df)
    df.to_csv(path, index=False)
    return path


def _set(col, row, value):
    def edit(df):
        df.loc[row, col] = value
        return df
    return edit


BAD = {
    "missing column": ("tracks", lambda df: df.drop(columns=["yVelocity"]), ["07_tracks.csv", "yVelocity", "missing"]),
    "unparsable": ("tracks", _set("xVelocity", 5, "fast"), ["07_tracks.csv", "row 7", "xVelocity", "'fast'"]),
    "NaN position": ("tracks", _set("yCenter", 3, "NaN"), ["07_tracks.csv", "row 5", "yCenter", "NaN"]),
    "empty value": ("tracks", _set("heading", 9, ""), ["07_tracks.csv", "row 11", "heading", "empty"]),
    "duplicate row": ("tracks", lambda df: pd.concat([df, df.iloc[[4]]], ignore_index=True),
                      ["07_tracks.csv", "duplicate (trackId, frame)"]),
    "frame outside": ("tracksMeta", _set("finalFrame", 0, "1"), ["07_tracks.csv", "outside [initialFrame, finalFrame]"]),
    "numFrames disagree": ("tracksMeta", lambda df: df.assign(numFrames=df["numFrames"].where(df.index != 1, "3")),
                           ["07_tracksMeta.csv", "row 3", "numFrames"]),
    "unknown track": ("tracksMeta", lambda df: df.iloc[1:], ["07_tracks.csv", "not in 07_tracksMeta.csv"]),
    "unknown class": ("tracksMeta", _set("class", 0, "tram"), ["07_tracksMeta.csv", "row 2", "class", "'tram'"]),
    "wrong recordingId": ("recordingMeta", _set("recordingId", 0, "8"), ["07_recordingMeta.csv", "recordingId"]),
    "truncated": ("tracks", None, ["07_tracks.csv"]),
    "infinite position": ("tracks", _set("xCenter", 4, "inf"), ["07_tracks.csv", "row 6", "xCenter", "'inf'", "finite"]),
    "infinite velocity": ("tracks", _set("yVelocity", 2, "-Infinity"), ["07_tracks.csv", "row 4", "yVelocity", "finite"]),
    "NaN velocity": ("tracks", _set("xVelocity", 8, "nan"), ["07_tracks.csv", "row 10", "xVelocity", "NaN"]),
    "NaN acceleration": ("tracks", _set("latAcceleration", 1, "NaN"), ["07_tracks.csv", "row 3", "latAcceleration"]),
    "infinite frame rate": ("recordingMeta", _set("frameRate", 0, "inf"), ["07_recordingMeta.csv", "frameRate", "finite"]),
    "trackId past int32": ("tracks", _set("trackId", 0, str(2**31)), ["07_tracks.csv", "row 2", "trackId", "32-bit"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_is_a_clear_error_and_writes_nothing(case, recording_dir, tmp_path, capsys):
    name, edit, expected = BAD[case]
    if edit is None:  # cut the file in the middle of a line, as an interrupted copy does
        path = recording_dir / "07_tracks.csv"
        text = path.read_text()
        path.write_text(text[: len(text) // 2])
    else:
        _edit(recording_dir, name, edit)
    with pytest.raises(RecordingError) as err:
        read_recording(recording_dir, 7, "inD")
    for piece in expected:
        assert piece in str(err.value)

    out = tmp_path / "tracks"
    assert main(["ingest", "--raw", str(recording_dir), "--out", str(out)]) == 1
    assert expected[0] in capsys.readouterr().err
    assert not out.exists()
    assert not list(tmp_path.glob(".tracks*")), "no temporary leftovers"


def test_missing_file(recording_dir):
    (recording_dir / "07_recordingMeta.csv").unlink()
    with pytest.raises(RecordingError, match="07_recordingMeta.csv: file missing"):
        read_recording(recording_dir, 7)


def test_dataset_vocabulary(recording_dir):
    def to_round_labels(df):
        df["class"] = df["class"].replace("truck_bus", "truck")
        df.loc[0, "class"] = "van"
        return df

    _edit(recording_dir, "tracksMeta", to_round_labels)
    with pytest.raises(RecordingError, match="'van'"):
        read_recording(recording_dir, 7, "inD")
    assert read_recording(recording_dir, 7, "rounD").tracks_meta["class"].iloc[0] == "van"


def test_an_unreadable_file_is_named_not_a_traceback(recording_dir, tmp_path, capsys):
    meta = recording_dir / "07_tracksMeta.csv"
    meta.unlink()
    meta.mkdir()  # a folder where the file belongs (what a permission problem also looks like to a reader)
    with pytest.raises(RecordingError, match="07_tracksMeta.csv: cannot be read"):
        read_recording(recording_dir, 7, "inD")
    assert main(["ingest", "--raw", str(recording_dir), "--out", str(tmp_path / "t")]) == 1
    err = capsys.readouterr().err
    assert "07_tracksMeta.csv: cannot be read" in err and "Traceback" not in err
