"""benchmarks/causal_edges.py: the causal trainer's learned parents on MuJoCo, fit as in learning."""

import gymnasium as gym
import numpy as np

from benchmarks import causal_edges
from sb3_invariant_mbrl.offline import shift

SMALL = "SpuriousCorrelation-v0"


def test_the_mask_is_fit_as_in_learning_and_finds_the_testbeds_parents():
    buffer = shift.collect_testbed_buffer(SMALL, "behaviour", 1000, 0)
    mask = causal_edges.learned_mask(buffer, 1000, seed=0, discovery="drop")  # the rule the records hold
    np.testing.assert_array_equal(mask, gym.make(SMALL).unwrapped.parents())


def test_random_action_data_truncate_at_the_time_limit():
    buffer = causal_edges.random_action_buffer("HalfCheetah-v4", 1500, seed=0)
    assert buffer.full and buffer.buffer_size == 1500  # exactly the 1500 steps asked for
    assert buffer.dones[:1500].sum() == 1 and buffer.timeouts[999, 0] == 1  # one episode end, a time-limit one
    actions = buffer.actions[:1500, 0]
    assert np.abs(actions).max() <= 1.0 and actions.std(axis=0).min() > 0.5  # uniform on [-1, 1]: std 0.577


def test_record_names_the_variables_predicted_from_themselves_alone():
    names = causal_edges.observation_names("HalfCheetah-v4", 17)
    assert names[0] == "rootz position" and names[8] == "rootx velocity" and names[16] == "ffoot velocity"
    assert causal_edges.observation_names("HalfCheetah-v4", 5) == [f"x{i}" for i in range(5)]
    mask = np.zeros((17, 23), dtype=bool)
    mask[np.arange(17), np.arange(17)] = True
    mask[0, 3] = mask[1, 17] = mask[1, 18] = True  # rows 0 and 1 read more than themselves
    record = causal_edges.mask_record("HalfCheetah-v4", "drop", "sac", 20000, 0, mask, 1.0)
    assert (record["edges"], record["possible"], record["action_edges"]) == (20, 391, 2)
    assert "rootz position" not in record["from_themselves_alone"] and "rooty position" not in record["from_themselves_alone"]
    assert len(record["from_themselves_alone"]) == 15 and "rootx velocity" in record["from_themselves_alone"]


def test_table_averages_over_seeds_and_keeps_what_every_seed_shares():
    def record(data, size, seed, edges, alone, rule="drop"):
        kept = dict(edges=edges, possible=10, action_edges=1, from_themselves_alone=alone)
        return dict(env="A-v0", rule=rule, data=data, size=size, seed=seed, **kept)

    text = causal_edges.table(
        [
            record("sac", 20000, 0, 4, ["u", "v"]),
            record("sac", 20000, 1, 6, ["v"]),
            record("random", 1500, 0, 3, []),
            record("random", 1500, 0, 8, [], rule="gated"),
        ]
    )
    rows = [line for line in text.splitlines() if line.startswith("| A-v0")]
    assert rows == [  # rules in RULES' order, random data first, then by N
        "| A-v0 | drop | random | 1500 | 1 | 3.0 | 10 | 1.0 | none |",
        "| A-v0 | drop | sac | 20000 | 2 | 5.0 | 10 | 1.0 | v |",
        "| A-v0 | gated | random | 1500 | 1 | 8.0 | 10 | 1.0 | none |",
    ]
