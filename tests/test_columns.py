"""The compact per-message columns of ingest (util/columns.py) hold exactly what a list would."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tapvla_convert.util.columns import FloatRows, Int64Column


def test_an_int_column_holds_int64_and_keeps_an_out_of_range_value_as_read() -> None:
    col = Int64Column()
    values = [5, -(2**63), 2**63 - 1, 1_700_000_000_123_456_789]
    for v in values:
        col.append(v)
    assert len(col) == 4 and col[-1] == values[-1] and list(col) == values
    assert col.array().dtype == np.int64 and col.array().tolist() == values
    assert col.slice(1, 3).tolist() == values[1:3]
    col.append(2**64 - 1)  # a damaged uint64 log time: kept as read, so the range check can name it
    assert col[-1] == 2**64 - 1 and len(col) == 5 and list(col)[:4] == values
    with pytest.raises(OverflowError):
        col.array()
    assert Int64Column().array().shape == (0,)


def test_float_rows_give_the_shapes_and_slices_a_list_of_values_would() -> None:
    rng = np.random.default_rng(3)
    vecs = [rng.normal(size=7) for _ in range(9)]
    rows = FloatRows()
    for v in vecs:
        rows.append(v.astype(np.float32) if len(rows) % 2 else v)  # float32 input is widened exactly
    want = np.asarray([v.astype(np.float32) if i % 2 else v for i, v in enumerate(vecs)], dtype=np.float64)
    assert np.array_equal(rows.array(), want)
    for lo, hi in ((0, 9), (2, 5), (-3, 9), (7, 20), (5, 2), (-20, 3)):
        assert np.array_equal(rows.rows(lo, hi), want[lo:hi]), (lo, hi)
    scalars = FloatRows()
    for x in (0.5, float("nan"), 3.0):
        scalars.append(x)
    assert scalars.array().shape == (3,) and np.isnan(scalars.array()[1])
    with pytest.raises(ValueError):
        rows.append(np.zeros(3))
    with pytest.raises(ValueError):
        scalars.append(np.zeros(3))
    assert FloatRows().array().shape == (0,)


def test_a_spilling_int_column_gives_back_every_value_and_leaves_no_file(tmp_path: Path) -> None:
    values = [3 * i - 7 for i in range(13)] + [1_700_000_000_123_456_789]
    col = Int64Column(tmp_path, block=4)
    for v in values:
        col.append(v)
    assert col._a._spilled == 12, "the older values went to the file"  # three blocks of 4; 2 in memory
    assert not list(tmp_path.iterdir()), "the column's file has no name"
    assert len(col) == len(values) and col.array().tolist() == values and list(col) == values
    for i in (0, 3, 4, 11, 12, 13, -1, -3, -14):
        assert col[i] == values[i], i
    for lo, hi in ((0, 14), (2, 9), (6, 8), (10, 14), (12, 13), (-3, 14), (5, 2), (0, 0)):
        assert col.slice(lo, hi).tolist() == values[lo:hi], (lo, hi)
    with pytest.raises(IndexError):
        col[14]
    col.append(2**64 - 1)  # out of int64 after a spill: the list keeps every value, the file is closed
    assert list(col) == values + [2**64 - 1] and col[3] == values[3]
    assert col._a._file is None


def test_spilling_float_rows_equal_rows_held_in_memory(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    vecs = [rng.normal(size=3) for _ in range(10)]
    held, spilled = FloatRows(), FloatRows(tmp_path, block=5)  # a block of 5 values: spills cut no row
    single = FloatRows(tmp_path, block=2, typecode="f")
    for v in vecs:
        held.append(v)
        spilled.append(v)
        single.append(v.astype(np.float32))
    assert spilled._a._spilled > 0 and single._a._spilled > 0
    assert np.array_equal(spilled.array(), held.array())
    for lo, hi in ((0, 10), (1, 4), (-2, 10), (3, 3), (8, 20)):
        assert np.array_equal(spilled.rows(lo, hi), held.rows(lo, hi)), (lo, hi)
    assert single.array().dtype == np.float32
    assert np.array_equal(single.array(), np.asarray(vecs, dtype=np.float32))
    assert not list(tmp_path.iterdir())
