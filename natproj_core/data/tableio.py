"""Parquet tables under a declared schema: validated on read and write, written atomically."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from fnmatch import fnmatch
from pathlib import Path
from typing import Iterator

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from natproj_core.common.errors import InputError
from natproj_core.common.faults import checkpoint


class TableError(InputError):
    """A table that breaks its contract; the message names the file, the column and the problem."""


def conform(df: pd.DataFrame, schema: pa.Schema, source: str) -> pa.Table:
    """Check `df` against `schema` and return it as an Arrow table of exactly that schema."""
    df = _with_defaults(df, schema)
    missing = [f.name for f in schema if f.name not in df.columns]
    if missing:
        raise TableError(f"{source}: missing column(s) {', '.join(missing)}")
    arrays = []
    for f in schema:
        col = df[f.name]
        if not f.nullable and col.isna().any():
            row = int(col.isna().to_numpy().argmax())
            raise TableError(f"{source}: column '{f.name}', row {row}: null value in a required column")
        try:
            arrays.append(pa.array(col.to_numpy() if col.dtype != object else col.tolist(), type=f.type, from_pandas=True))
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as exc:
            raise TableError(f"{source}: column '{f.name}': cannot be read as {f.type} ({exc})") from exc
    return pa.Table.from_arrays(arrays, schema=schema)


def _with_defaults(df: pd.DataFrame, schema: pa.Schema) -> pd.DataFrame:
    """A table written before a column with a default was added gets that column, filled with it."""
    added = {}
    for f in schema:
        default = (f.metadata or {}).get(b"default")
        if f.name not in df.columns and default is not None:
            value = default.decode()
            added[f.name] = (value == "true") if pa.types.is_boolean(f.type) else value
    return df.assign(**added) if added else df


def read_table(path: str | Path, schema: pa.Schema, filters=None) -> pd.DataFrame:
    """Read a Parquet file or a hive-partitioned folder and validate it against `schema`."""
    path = Path(path)
    if not path.exists():
        raise TableError(f"{path}: no such file or folder")
    try:
        if path.is_dir():
            table = ds.dataset(path, format="parquet", partitioning="hive").to_table(filter=filters)
        else:
            table = pq.read_table(path, filters=filters)
    except (pa.ArrowInvalid, OSError) as exc:
        raise TableError(f"{path}: not a readable Parquet table ({exc})") from exc
    df = table.to_pandas()
    for f in schema:  # hive partition keys come back as dictionaries/categoricals
        if f.name in df.columns and isinstance(df[f.name].dtype, pd.CategoricalDtype):
            df[f.name] = df[f.name].astype(str)
    table = conform(df, schema, str(path))
    return table.to_pandas()


@dataclass(frozen=True)
class Output:
    """One table a stage writes: its rows, where, its contract and its partition keys."""

    df: pd.DataFrame
    path: Path
    schema: pa.Schema
    partition_cols: tuple[str, ...] = ()


def write_table(df: pd.DataFrame, path: str | Path, schema: pa.Schema, partition_cols: list[str] | None = None) -> None:
    """Validate and write; a partitioned table is a folder swapped in whole, never half-written."""
    write_tables([Output(df, Path(path), schema, tuple(partition_cols or ()))])


def write_tables(outputs: list[Output], texts: dict[Path, str] | None = None) -> None:
    """A stage's outputs, in together: every table is validated, then every table (and text file)
    is written beside its destination, and only then are they all swapped in. An interruption
    before the swaps leaves every previous output as it was; its leftovers go at the next write."""
    tables = [(conform(o.df, o.schema, str(o.path)), o) for o in outputs]
    with ExitStack() as stack:
        for table, o in tables:
            tmp = stack.enter_context(atomic_path(o.path))
            if o.partition_cols:
                pq.write_to_dataset(table, tmp, partition_cols=list(o.partition_cols),
                                    basename_template="part-{i}.parquet")
                if table.num_rows == 0:
                    tmp.mkdir(parents=True, exist_ok=True)
                    pq.write_table(table, tmp / "empty.parquet")
            else:
                pq.write_table(table, tmp)
            checkpoint(f"wrote-{o.path.name}")
        for path, text in (texts or {}).items():
            stack.enter_context(atomic_path(path)).write_text(text)


@dataclass(frozen=True)
class TableOutput:
    """What a command writes as a Parquet table (file or folder) of one schema."""

    schema: pa.Schema

    @property
    def what(self) -> str:
        return f"{self.schema.metadata[b'name'].decode()} table"

    def owns(self, path: Path) -> bool:
        """A table this kind of output wrote: its schema's name says so (an earlier version's table,
        columns added since, counts), or it holds every column."""
        try:
            if path.is_dir():
                found = ds.dataset(path, format="parquet", partitioning="hive").schema
            else:
                found = pq.read_schema(path)
        except (pa.ArrowInvalid, OSError, ValueError):
            return False
        if (found.metadata or {}).get(b"name") == self.schema.metadata[b"name"]:
            return True
        return {f.name for f in self.schema} <= set(found.names)


@dataclass(frozen=True)
class FolderOutput:
    """What a command writes as a folder of its own files, named by `patterns` (fnmatch)."""

    what: str
    patterns: tuple[str, ...]

    def owns(self, path: Path) -> bool:
        return path.is_dir() and all(any(fnmatch(e.name, p) for p in self.patterns) for e in path.iterdir())


def check_output(out: str | Path, output: TableOutput | FolderOutput | pa.Schema, inputs: tuple[str | Path, ...] = (),
                 force: bool = False) -> None:
    """The one output policy of every command: refuse an output path that would destroy
    something, an input (or a folder holding one, or one inside it), or an existing file or folder
    that is not a previous output of this kind (a user's folder, the working directory). `force`
    allows the latter, never the former."""
    if isinstance(output, pa.Schema):
        output = TableOutput(output)
    out = Path(out).resolve()
    for given in inputs:
        inp = Path(given).resolve()
        if out == inp or out in inp.parents or inp in out.parents:
            raise TableError(f"{given}: the output {out} would overwrite this input")
    if out.exists() and not force and not output.owns(out):
        raise TableError(f"{out}: exists and is not a previous {output.what}; "
                         "choose another output path, or pass --force to replace it")


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary sibling of `path`; on success it replaces `path` (file or folder)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in (*path.parent.glob(f".{path.name}.tmp-*"), *path.parent.glob(f".{path.name}.old-*")):
        # What an interrupted earlier write left behind (a kill skips every cleanup).
        shutil.rmtree(stale, ignore_errors=True) if stale.is_dir() else stale.unlink(missing_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        yield tmp
        if path.is_dir() and not path.is_symlink():
            old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists():
            tmp.unlink()


def atomic_write_text(path: str | Path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; the result is an ordinary file
    os.replace(tmp, path)


def json_ready(v):
    """Non-finite numbers (no bound, no objective) as null, so that the file is strict JSON."""
    if isinstance(v, dict):
        return {k: json_ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_ready(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def json_text(v) -> str:
    return json.dumps(json_ready(v), indent=1) + "\n"
