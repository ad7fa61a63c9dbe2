"""The shared argument checks: integers in a range, finite numbers, a control env's slots."""

import numpy as np
import pytest

from edison.core.checks import as_slots, check_finite, check_int


def test_check_int_takes_integers_in_range_only():
    assert check_int("n", 3, 1) == 3 and check_int("n", np.int64(3), 1, 5) == 3
    assert type(check_int("n", np.int32(2), 0)) is int
    for bad in (True, 2.0, "2", None):
        with pytest.raises(ValueError, match="n must be an integer; got"):
            check_int("n", bad, 1)
    with pytest.raises(ValueError, match=r"^--seeds must be >= 1 \(got 0\)$"):
        check_int("--seeds", 0, 1)
    with pytest.raises(ValueError, match=r"^width must be in 3\.\.64 \(the board\); got 65$"):
        check_int("width", 65, 3, 64, "the board")


def test_slots_are_distinct_indices_of_the_env():
    np.testing.assert_array_equal(as_slots([2, 0], 3), [2, 0])
    assert as_slots([], 3).dtype == np.int64
    with pytest.raises(ValueError, match="must lie in 0..2"):
        as_slots([3], 3)
    with pytest.raises(ValueError, match="distinct"):
        as_slots([1, 1], 3)


def test_check_finite_takes_numbers_and_names_what_is_wrong():
    assert check_finite("w", 2) == 2.0 and check_finite("w", "1.5") == 1.5
    with pytest.raises(ValueError, match=r"w must be a number; got 'abc'"):
        check_finite("w", "abc")
    with pytest.raises(ValueError, match=r"w must be a number; got None"):
        check_finite("w", None)
    for bad in (float("nan"), float("inf"), "-inf"):
        with pytest.raises(ValueError, match="w must be finite"):
            check_finite("w", bad)
