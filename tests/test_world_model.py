"""The world-model networks and the MLE trainer on problems with known answers."""

import copy

import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.trainers import MLEModelTrainer, make_trainer
from sb3_invariant_mbrl.trainers.losses import multistep_mse
from sb3_invariant_mbrl.world_model import RecurrentDynamics, RunningNormalizer, TerminationModel

TINY_DYNAMICS = dict(encoder_hidden=(64,), latent_dim=64, gru_hidden=64, gru_layers=1)


def linear_system_sampler(seed: int = 0, obs_dim: int = 3, action_dim: int = 2, length: int = 3):
    """Windows of x' = A x + B u with a stable random A and random inputs, as a trainer's ``sample``."""
    generator = th.Generator().manual_seed(seed)
    a_matrix = 0.9 * th.linalg.qr(th.randn(obs_dim, obs_dim, generator=generator))[0]
    b_matrix = 0.5 * th.randn(obs_dim, action_dim, generator=generator)

    def sample(batch_size: int) -> TransitionWindows:
        states = [th.randn(batch_size, obs_dim, generator=generator)]
        actions = th.rand(length, batch_size, action_dim, generator=generator) * 2 - 1
        for t in range(length):
            states.append(states[-1] @ a_matrix.T + actions[t] @ b_matrix.T)
        return TransitionWindows(th.stack(states), actions, th.zeros(length, batch_size), th.zeros(length, batch_size))

    return sample


def test_mle_trainer_fits_a_known_linear_system_to_a_small_error():
    th.manual_seed(0)
    sample = linear_system_sampler()
    trainer = MLEModelTrainer(dynamics_kwargs=TINY_DYNAMICS, batch_size=64)
    trainer.setup(obs_dim=3, action_dim=2)
    test = sample(512)
    initial = multistep_mse(
        trainer.model.rollout(test.observations[0], 3, actions=test.actions).states[1:], test.observations[1:]
    ).item()
    for _ in range(600):
        trainer.update(sample)
    with th.no_grad():
        final = multistep_mse(
            trainer.model.rollout(test.observations[0], 3, actions=test.actions).states[1:], test.observations[1:]
        ).item()
    # the targets have variance ~1; a model that ignores its input would stay near `initial`
    assert final < 0.02 < initial
    assert final < 0.02 * initial


def test_rollout_is_open_loop_with_actions_and_closed_loop_with_a_policy():
    model = RecurrentDynamics(2, 1, **TINY_DYNAMICS)
    x0 = th.zeros(4, 2)
    open_loop = model.rollout(x0, 3, actions=th.zeros(3, 4, 1))
    assert open_loop.states.shape == (4, 4, 2) and open_loop.log_probs is None
    closed = model.rollout(x0, 3, actions=th.zeros(1, 4, 1), policy=lambda x: (th.zeros(x.shape[0], 1), th.ones(x.shape[0])))
    th.testing.assert_close(closed.states, open_loop.states)
    assert closed.log_probs.shape == (2, 4), "one log-prob per step the policy chose"
    with pytest.raises(ValueError, match="needs 3 actions"):
        model.rollout(x0, 3, actions=th.zeros(2, 4, 1))


def test_detached_feedback_stops_gradients_through_predicted_states_only():
    model = RecurrentDynamics(2, 1, **TINY_DYNAMICS)
    x0 = th.randn(4, 2, requires_grad=True)
    actions = th.zeros(2, 4, 1)
    model.rollout(x0, 2, actions=actions, detach_feedback=True).states[-1].sum().backward()
    detached_grad = x0.grad.clone()
    x0.grad = None
    model.rollout(x0, 2, actions=actions, detach_feedback=False).states[-1].sum().backward()
    # with detached feedback, x0 reaches x2 only through the GRU state (and not via the x1 residual path)
    assert not th.allclose(detached_grad, x0.grad)


def one_adam_step_by_hand(model: RecurrentDynamics, windows: TransitionWindows, detach_feedback: bool) -> list[th.Tensor]:
    """The parameters of a copy of ``model`` after one clipped Adam step on the multi-step MSE of ``windows``."""
    model = copy.deepcopy(model)
    optimizer = th.optim.Adam(model.parameters(), lr=1e-2)
    rollout = model.rollout(windows.observations[0], windows.length, actions=windows.actions, detach_feedback=detach_feedback)
    multistep_mse(rollout.states[1:], windows.observations[1:]).backward()
    nn.utils.clip_grad_norm_(list(model.parameters()), 1.0)
    optimizer.step()
    return [parameter.detach() for parameter in model.parameters()]


@pytest.mark.parametrize("detach_feedback", [True, False])
def test_mle_update_backpropagates_through_predicted_states_only_without_detach_feedback(detach_feedback):
    th.manual_seed(0)
    windows = linear_system_sampler(length=4)(32)
    trainer = MLEModelTrainer(
        dynamics_kwargs=TINY_DYNAMICS, batch_size=32, learning_rate=1e-2, detach_feedback=detach_feedback
    )
    trainer.setup(obs_dim=3, action_dim=2)
    expected = {flag: one_adam_step_by_hand(trainer.model, windows, flag) for flag in (True, False)}
    trainer.update(lambda batch_size: windows)
    after = [parameter.detach() for parameter in trainer.model.parameters()]
    for ours, theirs in zip(after, expected[detach_feedback]):
        th.testing.assert_close(ours, theirs)
    # the other choice moves the weights elsewhere, so the check above tells the two apart
    assert any(not th.allclose(ours, theirs, atol=1e-5) for ours, theirs in zip(after, expected[not detach_feedback]))


def test_normalizer_floors_std_and_round_trips():
    normalizer = RunningNormalizer(3)
    data = np.column_stack([np.random.default_rng(0).normal(5.0, 2.0, 1000), np.zeros(1000), np.full(1000, 3.0)])
    normalizer.update(data[:600])
    normalizer.update(data[600:])
    np.testing.assert_allclose(normalizer.mean.numpy(), data.mean(axis=0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(normalizer.std.numpy(), [data[:, 0].std(), 0.1, 0.1], rtol=1e-4)
    x = th.randn(5, 3)
    th.testing.assert_close(normalizer.denormalize(normalizer.normalize(x)), x)


def test_termination_loss_weights_the_rare_positive_class():
    model = TerminationModel(2, 1, net_arch=[8])
    states, actions = th.zeros(10, 2), th.zeros(10, 1)
    labels = th.tensor([1.0] + [0.0] * 9)
    logit = model(states, actions)[0].item()
    p = 1 / (1 + np.exp(-logit))
    expected = (-9.0 * np.log(p) - 9 * np.log(1 - p)) / 10  # pos_weight = 9 non-terminal / 1 terminal
    assert model.loss(states, actions, labels).item() == pytest.approx(expected, rel=1e-5)
    assert np.isfinite(model.loss(states, actions, th.zeros(10)).item())


def test_make_trainer_rejects_a_set_up_instance_and_unknown_types():
    trainer = MLEModelTrainer(dynamics_kwargs=TINY_DYNAMICS)
    trainer.setup(2, 1)
    with pytest.raises(ValueError, match="already set up"):
        make_trainer(trainer)
    with pytest.raises(TypeError, match="must be a name"):
        make_trainer(42)


def reference_statistics(batches: list[np.ndarray], min_std: float = 0.1, max_std: float = 10.0) -> tuple[th.Tensor, ...]:
    """The running statistics as the normalizer computed them before it moved its sums to the host: float64
    torch sums updated batch by batch, mean and std recomputed after each."""
    count, total, total_sq = (
        th.zeros((), dtype=th.float64),
        th.zeros(batches[0].shape[1], dtype=th.float64),
        th.zeros(batches[0].shape[1], dtype=th.float64),
    )
    for batch in batches:
        values = th.as_tensor(batch).to(th.float64)
        count, total, total_sq = count + values.shape[0], total + values.sum(dim=0), total_sq + (values**2).sum(dim=0)
    mean = total / count
    std = (total_sq / count - mean**2).clamp(min=0.0).sqrt().clamp(min_std, max_std)
    return count, total, total_sq, mean.float(), std.float()


def test_normalizer_statistics_are_exactly_the_eager_ones_and_load_old_files():
    rng = np.random.default_rng(1)
    batches = [rng.normal(3.0, 2.0, size=(n, 4)).astype(np.float32) for n in (1, 1, 2, 1, 7, 1)]
    normalizer = RunningNormalizer(4)
    for batch in batches[:3]:
        normalizer.update(batch)
    x = th.randn(5, 4)
    first = normalizer.normalize(x)  # a read in between brings the statistics up to date
    for batch in batches[3:]:
        normalizer.update(batch)
    expected = reference_statistics(batches)
    for name, value in zip(("count", "sum", "sum_sq", "mean", "std"), expected):
        assert th.equal(getattr(normalizer, name), value), name  # bit-identical, not merely close
    assert not th.equal(first, normalizer.normalize(x))
    # a state dict in the format saved before (the five buffers) loads, and updates continue from it exactly
    old_format = dict(zip(("count", "sum", "sum_sq", "mean", "std"), reference_statistics(batches[:4])))
    assert set(old_format) == set(RunningNormalizer(4).state_dict())
    loaded = RunningNormalizer(4)
    loaded.load_state_dict(old_format)
    for batch in batches[4:]:
        loaded.update(batch)
    assert all(th.equal(a, b) for a, b in zip(loaded.state_dict().values(), normalizer.state_dict().values()))


def scoring_world_model():
    """A WorldModel of 3 state variables and 2 action dimensions, only scored (issue 42's public API cases)."""
    from sb3_invariant_mbrl.learned_world_model import WorldModel

    th.manual_seed(0)
    return WorldModel(MLEModelTrainer(dynamics_kwargs=TINY_DYNAMICS), 3, 2, with_heads=False)


def windows_of(observations, actions) -> TransitionWindows:
    return TransitionWindows(observations, actions, None, None)  # type: ignore[arg-type]  (scoring reads neither)


@pytest.mark.parametrize(
    ("observations", "actions", "message"),
    [
        (th.zeros(4, 2), th.zeros(2, 4, 2), r"observations must be \(batch, obs_dim=3\), got shape \(4, 2\)"),
        (
            th.zeros(4, 3),
            th.zeros(2, 4, 5),
            r"actions must be \(k, batch=4, action_dim=2\), time first, got shape \(2, 4, 5\)",
        ),
        (
            th.zeros(4, 3),
            th.zeros(4, 2),
            r"got shape \(4, 2\) \(one step of a \(batch, action_dim\) tensor is actions\[None\]\)",
        ),
        (th.zeros(4, 3), th.zeros(2, 5, 2), r"actions must be \(k, batch=4, action_dim=2\)"),
        (th.zeros(4, 3), "up", "actions must be a tensor or an array of numbers, got str"),
    ],
)
def test_predict_refuses_shapes_that_do_not_fit_the_model(observations, actions, message):
    with pytest.raises(ValueError, match=message):
        scoring_world_model().predict(observations, actions)


def test_predict_and_prediction_error_take_numpy_arrays_as_tensors():
    world_model = scoring_world_model()
    observations, actions = np.random.default_rng(0).normal(size=(3, 4, 3)), np.zeros((2, 4, 2))
    predicted = world_model.predict(observations[0], actions)
    th.testing.assert_close(predicted, world_model.predict(th.as_tensor(observations[0]).float(), th.zeros(2, 4, 2)))
    error = world_model.prediction_error(windows_of(observations, actions))
    expected = world_model.prediction_error(windows_of(th.as_tensor(observations).float(), th.zeros(2, 4, 2)))
    np.testing.assert_allclose(error.normalized, expected.normalized)


@pytest.mark.parametrize(
    ("windows", "variables", "message"),
    [
        (windows_of(th.zeros(1, 4, 3), th.zeros(0, 4, 2)), None, "windows must hold T >= 1 transitions"),
        (windows_of(th.zeros(3, 4, 3), th.zeros(4, 4, 2)), None, "got 3 observations and 4 actions per window"),
        (windows_of(th.zeros(3, 0, 3), th.zeros(2, 0, 2)), None, "No windows to score the model on"),
        (windows_of(th.zeros(3, 4, 2), th.zeros(2, 4, 2)), None, r"windows.observations\[0\] must be \(batch, obs_dim=3\)"),
        (windows_of(th.zeros(3, 4, 3), th.zeros(2, 4, 1)), None, r"actions must be \(k, batch=4, action_dim=2\)"),
        (windows_of(th.zeros(4, 3), th.zeros(2, 4, 2)), None, r"windows.observations must be \(T \+ 1, batch, obs_dim\)"),
        (windows_of(th.zeros(3, 4, 3), th.zeros(2, 4, 2)), [], r"variables must be a non-empty list .* \[0, 3\)"),
        (windows_of(th.zeros(3, 4, 3), th.zeros(2, 4, 2)), [7], r"variables must be .* got \[7\]"),
        (windows_of(th.zeros(3, 4, 3), th.zeros(2, 4, 2)), [-1], r"variables must be .* got \[-1\]"),
    ],
)
def test_prediction_error_refuses_windows_and_variables_that_do_not_fit(windows, variables, message):
    with pytest.raises(ValueError, match=message):
        scoring_world_model().prediction_error(windows, variables=variables)
