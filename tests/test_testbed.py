"""The spurious-correlation testbed, the input-sensitivity measure and the `shift` command."""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_invariant_mbrl  # noqa: F401  (registers the testbed ids)
from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS
from sb3_invariant_mbrl.offline import shift
from sb3_invariant_mbrl.offline.cli import main
from sb3_invariant_mbrl.offline.evaluate import FitConfig
from sb3_invariant_mbrl.offline.report import read_csv
from sb3_invariant_mbrl.offline.shift import collect_testbed_buffer, nonparent_reliance, shift_run
from sb3_invariant_mbrl.sensitivity import input_sensitivity
from sb3_invariant_mbrl.world_model.normalizer import RunningNormalizer


def test_testbed_ids_are_registered_with_time_limits():
    for env_id, kwargs in TESTBED_ENVS.items():
        env = gym.make(env_id)
        assert env.observation_space.shape == (2 * kwargs["n_pairs"],) and env.action_space.shape == (kwargs["n_pairs"],)
        assert env.spec.max_episode_steps == 100


def test_next_state_depends_on_the_documented_parents_only():
    env = gym.make("SpuriousCorrelation-v0").unwrapped
    parents = env.parents()
    n = env.n_pairs
    base_state, base_action = np.array([0.3, -0.2, 0.5, -1.0]), np.array([0.4, -0.7])

    def next_state(state, action):
        env.reset(seed=0)
        env.state = state.copy()
        env.np_random = np.random.default_rng(123)  # the same noise for every call
        return env.step(action)[0].astype(np.float64)

    reference = next_state(base_state, base_action)
    for j in range(2 * n + n):
        state, action = base_state.copy(), base_action.copy()
        if j < 2 * n:
            state[j] += 0.5
        else:
            action[j - 2 * n] += 0.2
        changed = np.abs(next_state(state, action) - reference) > 1e-9
        np.testing.assert_array_equal(changed, parents[:, j], err_msg=f"input {j}")


def test_behaviour_policy_makes_the_distractor_predict_the_action_and_the_shift_breaks_it():
    corr = {}
    for policy in ("behaviour", "shifted"):
        buffer = collect_testbed_buffer("SpuriousCorrelation-v0", policy, 2000, seed=0)
        distractor, action = buffer.observations[:2000, 0, 2], buffer.actions[:2000, 0, 0]
        corr[policy] = np.corrcoef(distractor, action)[0, 1]
    assert corr["behaviour"] > 0.85 and corr["shifted"] < -0.85
    assert buffer.timeouts[:2000, 0].sum() == 2000 // 100 == buffer.dones[:2000, 0].sum()


class LinearModel:
    """A stand-in dynamics model ``x1 = x0 @ W.T + a @ V.T`` with known input sensitivities."""

    def __init__(self, w: th.Tensor, v: th.Tensor):
        self.w, self.v = w, v

    def rollout(self, x0, horizon, actions):
        return SimpleNamespace(states=th.stack([x0, x0 @ self.w.T + actions[0] @ self.v.T]))


def test_input_sensitivity_is_the_absolute_jacobian_in_normalized_space():
    w, v = th.tensor([[1.0, -2.0], [0.5, 0.0]]), th.tensor([[3.0], [-1.0]])
    normalizer = RunningNormalizer(2, 0.0, 100.0)
    observations = th.randn(2, 50, 2)
    normalizer.update(observations.reshape(-1, 2).numpy())
    windows = TransitionWindows(observations, th.rand(1, 50, 1), th.zeros(1, 50), th.zeros(1, 50))
    sensitivity = input_sensitivity(LinearModel(w, v), windows, normalizer)
    np.testing.assert_allclose(sensitivity, np.abs(th.cat([w, v], dim=1).numpy()), rtol=1e-6)


def test_nonparent_reliance_hand_values():
    sensitivity = np.array([[1.0, 0.5, 2.0], [0.2, 4.0, 0.0]])
    parents = np.array([[True, False, True], [False, True, False]])
    nonparent, parent, reliance = nonparent_reliance(sensitivity, parents)
    assert (nonparent, parent) == pytest.approx((0.3, 2.75))
    assert reliance == pytest.approx((0.5 / 1.5 + 0.1 / 4.0) / 2)


def test_shift_command_writes_errors_and_reliance_and_resumes(tmp_path, capsys):
    output = tmp_path / "shift.csv"
    args = [
        "shift",
        "SpuriousCorrelation-v0",
        "--sizes",
        "300",
        "--seeds",
        "0",
        "1",
        "--trainers",
        "mle",
        "invariant_literal",
        "--updates",
        "4",
        "--hidden",
        "8",
        "--batch-size",
        "16",
        "--horizons",
        "1",
        "2",
        "--test-size",
        "200",
        "--output",
        str(output),
        "--no-progress",
    ]
    assert main(args) == 0
    rows = read_csv(output)
    assert len(rows) == 2 * 2 * 2 * 2  # trainers x seeds x tests x horizons
    assert {row["test"] for row in rows} == {"in_distribution", "shifted"}
    reliance = read_csv(tmp_path / "shift_reliance.csv")
    assert len(reliance) == 4 and all(row["reliance"] > 0 for row in reliance)
    assert (tmp_path / "shift.png").exists() and (tmp_path / "shift_reliance.png").exists()
    first = output.read_text()
    assert main([*args, "--resume", "--seeds", "0", "1", "2"]) == 0
    rows = read_csv(output)
    assert len(rows) == 3 * 2 * 2 * 2 and output.read_text().startswith(first)  # seed 2 added, earlier runs kept as they were
    assert "shifted" in capsys.readouterr().out


def test_shift_command_bad_inputs_are_one_line_errors(tmp_path, capsys):
    base = ["shift", "SpuriousCorrelation-v0", "--sizes", "300", "--output", str(tmp_path / "s.csv")]
    assert main([*base, "--trainer-kwargs", '{"mlee": {}}']) == 2
    assert "--trainer-kwargs" in capsys.readouterr().err
    assert main(["shift", str(tmp_path / "missing.pkl"), "--sizes", "300"]) == 2
    assert "No replay buffer" in capsys.readouterr().err


def _testbed_arrays(data) -> list[np.ndarray]:
    """The training transitions and both test sets' transitions of ``data``, as arrays."""
    buffers = [data.train, *(buffer for buffer, _ in data.tests.values())]
    return [array for buffer in buffers for array in (buffer.observations, buffer.actions)]


def test_testbed_data_vary_with_the_seed_and_repeat_for_the_same_seed():
    def draw(seed, fixed=None):
        return _testbed_arrays(shift.testbed_data("SpuriousCorrelation-v0", [200], 100, 2, 50, seed=fixed).for_seed(seed))

    first, again, other = draw(3), draw(3), draw(4)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    assert not any(np.array_equal(a, b) for a, b in zip(first, other))  # training data and both test sets differ
    # a fixed data seed keeps the data of every run (seed 0: the data of the results measured before they varied)
    assert all(np.array_equal(a, b) for a, b in zip(draw(4, fixed=3), first))
    assert all(np.array_equal(a, b) for a, b in zip(draw(0), draw(7, fixed=0)))


def test_shift_runs_of_two_seeds_are_fit_on_different_testbed_data():
    # the normalizer is fit on the training data alone: equal statistics would mean equal data
    data = shift.testbed_data("SpuriousCorrelation-v0", [200], 100, 1, 50)
    means = []
    for seed in (0, 1, 0):
        recorded = []
        shift_run(
            ("mle", {}),
            data,
            200,
            seed,
            (1,),
            FitConfig(updates=1, batch_size=8, hidden=8),
            on_fit=lambda done, trainer, normalizer: recorded.append(normalizer.mean.clone()),  # noqa: B023
        )
        means.append(recorded[-1])
    assert not th.equal(means[0], means[1]) and th.equal(means[0], means[2])
