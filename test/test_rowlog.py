from __future__ import annotations

import numpy as np
import pytest

from prior_slam.core.rowlog import RowLog


def test_rows_survive_growth_in_order() -> None:
    log = RowLog(4, capacity=2)
    rows = [(float(i), i * 0.5, -i, i % 3) for i in range(37)]
    for r in rows:
        log.append(r)
    assert len(log) == 37
    np.testing.assert_array_equal(log.array(), np.asarray(rows, dtype=np.float64))
    np.testing.assert_array_equal(log[-1], rows[-1])
    assert log.nbytes == 64 * 4 * 8            # doubled from 2 rows to 64


def test_an_array_handed_out_is_read_only_and_stays_as_it_was() -> None:
    log = RowLog(2, capacity=1)
    log.append((1.0, 2.0))
    before = log.array()
    for k in range(10):                         # grows past the first buffer
        log.append((k, k))
    assert before.shape == (1, 2) and before.tolist() == [[1.0, 2.0]]
    with pytest.raises(ValueError):
        before[0, 0] = 5.0
    log.clear()
    assert len(log) == 0 and not log and log.array().shape == (0, 2)
    assert before.tolist() == [[1.0, 2.0]]


def test_a_row_of_the_wrong_length_is_refused_not_broadcast() -> None:
    log = RowLog(4)
    with pytest.raises(ValueError, match='a row of 1 values for a table 4 wide'):
        log.append((1.0,))
    assert len(log) == 0
