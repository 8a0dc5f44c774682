import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from vgmr.data import KINDS, DataError, ImageDataset, columns, decode_image, read_dataset, schema, write_shard
from vgmr.data.schema import IMAGE_COLUMNS


def _value(column, rng, row):
    """A value of `column`'s type; images as uint8 arrays, which the writer encodes."""
    if column.name in IMAGE_COLUMNS:
        return rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
    if pa.types.is_list(column.type):
        if pa.types.is_floating(column.type.value_type):
            return [float(x) for x in rng.standard_normal(4).astype(np.float32)]
        return [f"pick up red {i}" for i in range(row % 3)]
    if pa.types.is_boolean(column.type):
        return bool(row % 2)
    if pa.types.is_integer(column.type):
        return row - 1
    return f'{{"row": {row}, "column": "{column.name}"}}'


def _rows(kind, n=3, seed=0):
    rng = np.random.default_rng(seed)
    return [{c.name: _value(c, rng, row) for c in columns(kind)} for row in range(n)]


@pytest.mark.parametrize("kind", list(KINDS))
def test_round_trip_every_kind(tmp_path, kind):
    rows = _rows(kind)
    path = write_shard(rows, tmp_path / kind / "shard-00000.parquet", kind)
    table = read_dataset(tmp_path / kind, kind)
    assert table.schema.names == schema(kind).names
    assert table.num_rows == len(rows)
    stored = ImageDataset(path, kind)
    for row, back in zip(rows, stored):
        for name, value in row.items():
            if name in IMAGE_COLUMNS:
                np.testing.assert_array_equal(back[name], value)
                assert back[name].dtype == np.uint8
            elif isinstance(value, list) and value and isinstance(value[0], float):
                np.testing.assert_allclose(back[name], value, rtol=1e-6)
            else:
                assert back[name] == value, name
    assert os.listdir(path.parent) == [path.name]  # no temporary file left behind


def test_png_bytes_are_stored_as_given_and_decode(tmp_path):
    rows = _rows("dynamics", n=1)
    write_shard(rows, tmp_path / "a.parquet", "dynamics")
    png = read_dataset(tmp_path / "a.parquet", "dynamics", columns=["image"]).column("image")[0].as_py()
    assert png.startswith(b"\x89PNG")
    np.testing.assert_array_equal(decode_image(png), rows[0]["image"])


def test_reader_names_the_missing_column_and_the_file(tmp_path):
    write_shard(_rows("demos"), tmp_path / "shard-00000.parquet", "demos")
    table = pq.read_table(tmp_path / "shard-00000.parquet").drop_columns(["distance"])
    pq.write_table(table, tmp_path / "shard-00001.parquet")
    with pytest.raises(DataError, match=r"shard-00001\.parquet: missing column 'distance'"):
        read_dataset(tmp_path, "demos")


def test_reader_names_a_mistyped_column(tmp_path):
    table = pq.read_table(write_shard(_rows("demos"), tmp_path / "x.parquet", "demos"))
    table = table.set_column(table.schema.get_field_index("distance"), "distance",
                             pa.array(["far"] * table.num_rows))
    pq.write_table(table, tmp_path / "x.parquet")
    with pytest.raises(DataError, match=r"x\.parquet: column 'distance' has type string; .* needs int32"):
        read_dataset(tmp_path, "demos")


def test_reader_errors_name_the_path(tmp_path):
    with pytest.raises(DataError, match="no parquet shards"):
        read_dataset(tmp_path, "demos")
    with pytest.raises(DataError, match="missing.parquet: no such file"):
        read_dataset([tmp_path / "missing.parquet"], "demos")
    (tmp_path / "bad.parquet").write_bytes(b"not parquet")
    with pytest.raises(DataError, match="bad.parquet: not a readable parquet file"):
        read_dataset(tmp_path, "demos")
    with pytest.raises(ValueError, match="unknown dataset kind 'demo'; allowed: demos"):
        read_dataset(tmp_path, "demo")


def test_writer_and_column_selection_name_bad_columns(tmp_path):
    rows = _rows("critic")
    del rows[1]["delta_d"]
    with pytest.raises(ValueError, match=r"row 1 .*missing columns \['delta_d'\]"):
        write_shard(rows, tmp_path / "c.parquet", "critic")
    write_shard(_rows("critic"), tmp_path / "c.parquet", "critic")
    assert read_dataset(tmp_path, "critic", columns=["delta_d"]).column_names == ["delta_d"]
    with pytest.raises(ValueError, match="columns \\['Δd'\\] are not in dataset kind 'critic'"):
        read_dataset(tmp_path, "critic", columns=["Δd"])


def test_image_dataset_indexing(tmp_path):
    write_shard(_rows("critic", n=2), tmp_path / "0.parquet", "critic")
    write_shard(_rows("critic", n=3, seed=1), tmp_path / "1.parquet", "critic")
    data = ImageDataset(tmp_path, "critic", columns=["image", "delta_d"])
    assert len(data) == 5
    assert list(data[-1]) == ["image", "delta_d"]
    assert data[-1]["image"].shape == (8, 8, 3)
    with pytest.raises(IndexError):
        data[5]
