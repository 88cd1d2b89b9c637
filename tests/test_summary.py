"""sb3_invariant_mbrl.summary and sb3_invariant_mbrl.files: the one statistics helper and the one atomic write."""

import math

import numpy as np
import pytest
from scipy import stats

from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.summary import format_mean_sem, mean_sem, mean_std_sem, t_interval


def test_mean_std_and_standard_error_use_the_sample_deviation():
    mean, std, sem = mean_std_sem([1.0, 2.0, 6.0])
    assert mean == 3.0 and std == pytest.approx(math.sqrt(7.0)) and sem == pytest.approx(math.sqrt(7.0 / 3))
    assert math.isnan(mean_sem([4.0])[1]) and mean_std_sem([4.0], lone=0.0) == (4.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        mean_std_sem([])


def test_formatted_mean_and_error_and_a_lone_value():
    assert format_mean_sem([1.0, 2.0, 6.0]) == "3.0 ± 1.5"
    assert format_mean_sem([4.0]) == "4.0 ± nan" and format_mean_sem([4.0], lone_value=True) == "4.0"


def test_t_interval_matches_scipy():
    values = [0.7, 0.9, 0.8, 1.1]
    mean, sem, low, high = t_interval(values)
    expected = stats.t.interval(0.95, len(values) - 1, loc=np.mean(values), scale=stats.sem(values))
    np.testing.assert_allclose([mean, sem, low, high], [np.mean(values), stats.sem(values), *expected])
    assert all(math.isnan(x) for x in t_interval([1.0])[1:])


def test_an_atomic_write_replaces_the_file_whole_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "folder" / "table.csv"
    write_atomically(path, "a,b\n1,2\n")
    write_atomically(path, "a,b\n3,4\n")
    assert path.read_text() == "a,b\n3,4\n" and [p.name for p in path.parent.iterdir()] == ["table.csv"]
