"""Parquet shards of PNG images: atomic writer, validating reader, lazy image dataset.

Never pickles: images are PNG bytes, states and tasks JSON text, everything else plain
arrow types (`vgmr.data.schema`). A reader checks every file against the kind's schema and
names the file and the missing or mismatched column, so that training stops before it
starts on bad data.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from vgmr.data.schema import IMAGE_COLUMNS, schema
from vgmr.data.schema import columns as kind_columns
from vgmr.errors import InputError, writing


class DataError(InputError):
    """Missing, corrupt or mismatched data; the message names the file and the problem."""


def encode_image(image: np.ndarray) -> bytes:
    """PNG bytes of a uint8 (H, W, 3) image; level 1 because collection is CPU-bound."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image of dtype {image.dtype} and shape {image.shape}; allowed: uint8 (H, W, 3)")
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def decode_image(png: bytes) -> np.ndarray:
    """The uint8 (H, W, 3) image of PNG bytes."""
    with Image.open(io.BytesIO(png)) as image:
        return np.asarray(image.convert("RGB"), dtype=np.uint8)


def _cell(name: str, value: Any) -> Any:
    """A row value as stored: arrays in image columns become PNG, dicts become JSON."""
    if name in IMAGE_COLUMNS and isinstance(value, np.ndarray):
        return encode_image(value)
    if isinstance(value, dict):
        # Key order kept: a state's pieces are in task order, which State.from_dict relies on.
        return json.dumps(value)
    return value


def write_shard(rows: Sequence[dict[str, Any]], path: str | Path, kind: str) -> Path:
    """Write `rows` (dicts keyed by the columns of `kind`) as one parquet file, atomically.

    Images may be uint8 arrays (encoded to PNG here) or PNG bytes; states and tasks dicts
    or JSON text. The file appears complete or not at all: it is written beside its final
    name and renamed, so an interrupted run never leaves a truncated shard behind.
    """
    path = Path(path)
    names = [c.name for c in kind_columns(kind)]
    for number, row in enumerate(rows):
        if set(row) != set(names):
            missing, extra = sorted(set(names) - set(row)), sorted(set(row) - set(names))
            raise ValueError(f"row {number} for {path} ({kind}): missing columns {missing}, unknown columns {extra}")
    data = {name: [_cell(name, row[name]) for row in rows] for name in names}
    table = pa.Table.from_pydict(data, schema=schema(kind))
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with writing(path):  # pyarrow's errors name no file
            pq.write_table(table, temporary)
            os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)
    return path


def shard_files(source: str | Path | Iterable[str | Path], kind: str) -> list[Path]:
    """The parquet files of `source`: a directory (its *.parquet, sorted), a file, or a list."""
    if isinstance(source, (str, Path)):
        source = Path(source)
        if source.is_dir():
            files = sorted(source.glob("*.parquet"))
            if not files:
                raise DataError(f"{source}: no parquet shards of dataset kind {kind!r}; collect them first "
                                "(`vgmr collect`)")
            return files
        source = [source]
    files = [Path(f) for f in source]
    for file in files:
        if not file.is_file():
            raise DataError(f"{file}: no such file (dataset kind {kind!r}); collect it first (`vgmr collect`)")
    return files


def check_schema(file: Path, kind: str) -> None:
    """Raise DataError naming `file` and the first column of `kind` it lacks or mistypes."""
    try:
        found = pq.read_schema(file)
    except (pa.ArrowException, OSError) as error:
        raise DataError(f"{file}: not a readable parquet file ({error})") from None
    for column in kind_columns(kind):
        if column.name not in found.names:
            raise DataError(f"{file}: missing column {column.name!r} ({column.doc}) of dataset kind {kind!r}; "
                            f"the file has: {', '.join(found.names)}")
        actual = found.field(column.name).type
        if actual != column.type:
            raise DataError(f"{file}: column {column.name!r} has type {actual}; dataset kind {kind!r} "
                            f"needs {column.type} ({column.doc})")


def read_dataset(
    source: str | Path | Iterable[str | Path],
    kind: str,
    columns: Sequence[str] | None = None,
    as_pandas: bool = False,
):
    """Every shard of `source` as one table, each file validated against `kind` first.

    `columns` reads only those (they must belong to `kind`); `as_pandas` returns a
    DataFrame instead of a `pyarrow.Table`.
    """
    wanted = _wanted(kind, columns)
    tables = []
    for file in shard_files(source, kind):
        check_schema(file, kind)
        tables.append(pq.read_table(file, columns=wanted).cast(schema_subset(kind, wanted)))
    table = pa.concat_tables(tables)
    return table.to_pandas() if as_pandas else table


def schema_subset(kind: str, names: Sequence[str]) -> pa.Schema:
    full = schema(kind)
    return pa.schema([full.field(name) for name in names])


def _wanted(kind: str, names: Sequence[str] | None) -> list[str]:
    allowed = [c.name for c in kind_columns(kind)]
    if names is None:
        return allowed
    unknown = [n for n in names if n not in allowed]
    if unknown:
        raise ValueError(f"columns {unknown} are not in dataset kind {kind!r}; allowed: {', '.join(allowed)}")
    return list(names)


class ImageDataset:
    """Rows of a dataset with images decoded on access, so RAM holds only the PNG bytes.

    `dataset[i]` is a dict: image columns as uint8 (H, W, 3) arrays, the others as their
    Python values (str, int, bool, list). Torch-free; a torch `DataLoader` takes it as is.
    """

    def __init__(self, source, kind: str, columns: Sequence[str] | None = None):
        # Columns stay arrow arrays (images as PNG bytes), chunked per shard: one combined
        # binary array would overflow its 32-bit offsets past 2 GiB, and Python objects for
        # every row would take several times the memory. Rows are converted on access.
        self._table = read_dataset(source, kind, columns=columns)
        self.kind = kind
        self.columns = self._table.column_names

    def __len__(self) -> int:
        return self._table.num_rows

    def __getitem__(self, index: int) -> dict[str, Any]:
        length = len(self)
        if not -length <= index < length:
            raise IndexError(f"index {index} out of range for {length} rows")
        row = {n: self._table.column(n)[index % length].as_py() for n in self.columns}
        return {n: decode_image(v) if n in IMAGE_COLUMNS else v for n, v in row.items()}
