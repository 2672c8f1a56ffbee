"""Table contracts: the JSON exports agree with the code, and tables are validated."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

import schemas
from natproj_core.data.tableio import TableError, read_table, write_table

SCHEMA_DIR = Path(schemas.__file__).parent


@pytest.mark.parametrize("name", sorted(schemas.ALL))
def test_json_export_matches_code(name):
    exported = json.loads((SCHEMA_DIR / f"{name}.json").read_text())
    assert exported == schemas.to_json(schemas.ALL[name]), "run `python -m schemas` to refresh the exports"
    assert exported["version"] == schemas.VERSION
    assert all("unit" in f for f in exported["fields"] if f["type"] == "double")


def _slices(n=3):
    return pd.DataFrame({"experiment": "e", "step": range(n), "dataset": "inD", "recording_id": 1,
                         "track_id": 2, "x": 1.0, "y": 2.0})


def test_round_trip_partitioned(tmp_path):
    write_table(_slices(), tmp_path / "s", schemas.SLICES, ["experiment"])
    back = read_table(tmp_path / "s", schemas.SLICES)
    assert list(back.columns) == schemas.SLICES.names and len(back) == 3


def test_write_rejects_and_leaves_nothing(tmp_path):
    with pytest.raises(TableError, match="missing column.*track_id"):
        write_table(_slices().drop(columns="track_id"), tmp_path / "s.parquet", schemas.SLICES)
    bad = _slices().astype({"x": object})
    bad.loc[1, "x"] = "left"
    with pytest.raises(TableError, match="column 'x'"):
        write_table(bad, tmp_path / "s.parquet", schemas.SLICES)
    assert list(tmp_path.iterdir()) == []


def test_read_names_file_and_column(tmp_path):
    _slices().drop(columns="y").to_parquet(tmp_path / "s.parquet")
    with pytest.raises(TableError, match=r"s\.parquet: missing column\(s\) y"):
        read_table(tmp_path / "s.parquet", schemas.SLICES)
