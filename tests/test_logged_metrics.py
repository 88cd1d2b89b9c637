"""benchmarks/logged_metrics.py and run_one's diagnostics: every train() call's values are kept once, per interval."""

import math
import warnings

from benchmarks import agents
from benchmarks.logged_metrics import StepValues, interval_means
from sb3_invariant_mbrl import SACSVG


def test_interval_means_average_each_key_inside_its_interval_and_leave_gaps_empty():
    observations = [(1, {"a": 1.0}), (5, {"a": 3.0, "b": 10.0}), (6, {"a": 5.0}), (12, {"b": 2.0})]
    means = interval_means(observations, [5, 10, 15])
    assert means == {"a": [2.0, 5.0, None], "b": [10.0, None, 2.0]}


def test_step_values_read_every_train_call_exactly_once_despite_sb3_dumps_in_between():
    model = SACSVG("Pendulum-v1", **agents.tiny_sac_svg_kwargs(horizon=0, learning_starts=50))  # SAC's train(): fast
    observations = []
    model.learn(450, callback=StepValues(("train/",), observations), log_interval=1)  # a dump after every episode (200 steps)
    counts = [int(values["train/n_updates"]) for _, values in observations]
    assert counts == list(range(1, len(counts) + 1)) and len(counts) >= 390  # no train() call read twice or lost
    assert all("train/actor_loss" in values and "train/critic_loss" in values for _, values in observations)


def test_run_one_keeps_the_train_values_and_the_held_out_model_error_per_checkpoint(monkeypatch):
    kwargs = agents.tiny_sac_svg_kwargs(horizon=2, learning_starts=50, value_expansion_starts=50)
    tiny = agents.Agent("SACSVG", {k: v for k, v in kwargs.items() if k not in ("seed", "device")})
    monkeypatch.setitem(agents.AGENTS, "tiny", tiny)
    record = agents.run_one(
        "tiny", "Pendulum-v1", 0, [150, 300], eval_episodes=1, diagnostics=agents.Diagnostics(model_error_every=75)
    )
    metrics = record["metrics"]
    assert len(metrics["train/critic_loss"]) == 2 and all(math.isfinite(v) for v in metrics["train/critic_loss"])
    # the callback scores once per learn() call: the model frozen at step 75 (225) on the 75 steps after it
    for k in (1, 2, 3):
        assert all(v is not None and v > 0 for v in metrics[f"model_error/model/h{k}"])
    assert metrics["train/value_expansion"] == [1.0, 1.0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert "metrics" not in agents.run_one("tiny", "Pendulum-v1", 0, [60], eval_episodes=1)
    assert not [w for w in caught if "Monitor" in str(w.message)]  # the eval env is wrapped as evaluate_policy asks
