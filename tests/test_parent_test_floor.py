"""The floor diagnostic (benchmarks/parent_test_floor.py) counts the rule's own decision, and its table reads its records."""

import pytest

from benchmarks import parent_test_floor as floor
from benchmarks.causal_edges import random_action_buffer
from sb3_invariant_mbrl.trainers.tested_discovery import TestedDropDiscovery


@pytest.fixture(scope="module")
def record():
    return floor.floor_record(random_action_buffer("Hopper-v4", 400, 0), 400, 0)


def test_the_default_floor_count_is_the_rules_mask_and_lower_floors_keep_more(record):
    kept = [record["kept_at"][str(value)] for value in floor.FLOORS]  # FLOORS falls from the default to 0
    assert kept == sorted(kept) and kept[-1] == record["significant"]
    assert kept[0] + record["untested"] == record["edges"]  # floor_record also checks it against the mask
    assert record["tested"] + record["untested"] == record["possible"] == 11 * 14
    assert len(record["pvalues"]) == len(record["rises"]) == 11 and len(record["rises"][0]) == 14


def test_the_recorder_gives_the_rule_its_method_back():
    original = TestedDropDiscovery.drop_errors
    with floor.recorded_tests() as seen:
        assert TestedDropDiscovery.drop_errors is not original and seen == []
    assert TestedDropDiscovery.drop_errors is original


def test_table_averages_each_env_and_size_over_seeds():
    def made_up(seed: int, kept: int) -> dict:
        counts = {str(value): kept + index for index, value in enumerate(floor.FLOORS)}
        return {"env": "A-v0", "size": 1500, "seed": seed, "scored": 150, "tested": 10, "significant": 9, "kept_at": counts}

    text = floor.table([made_up(0, 2), made_up(1, 4)])
    assert "| A-v0 | 1500 | 2 | 150 | 10 | 9.0 | 3.0 | 4.0 | 5.0 | 6.0 | 7.0 |" in text
