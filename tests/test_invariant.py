"""Tests of the invariance loss, the invariant model trainer and InvariantSACSVG."""

import csv
import inspect
import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_invariant_mbrl.algorithms.invariant_sac_svg import InvariantSACSVG
from sb3_invariant_mbrl.algorithms.sac_svg import SACSVG
from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.trainers import (
    TRAINERS,
    InvariantModelTrainer,
    LiteralInvariantModelTrainer,
    MLEModelTrainer,
    ModelTrainer,
    make_trainer,
)
from sb3_invariant_mbrl.trainers.losses import invariance_loss, multistep_mse, variable_critic_input
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics
from tests.conftest import tiny_sac_svg_kwargs

TINY_DYNAMICS = dict(encoder_hidden=(32,), latent_dim=32, gru_hidden=32, gru_layers=1)
OBS_DIM, ACTION_DIM, WINDOW = 4, 2, 3


# ---------------------------------------------------------------------- invariance_loss


def numpy_invariance_loss(pred_1: np.ndarray, pred_2: np.ndarray, reverse: bool = False) -> float:
    """The appendix pseudocode, element by element: mean over rows of KL(p1 || p2) (or KL(p2 || p1))."""
    n = pred_1.shape[0]
    phi_1, phi_2 = np.zeros((n, n)), np.zeros((n, n))
    for a in range(n):
        for b in range(n):
            phi_1[a, b] = pred_1[a] @ pred_2[b] / (np.linalg.norm(pred_1[a]) * np.linalg.norm(pred_2[b]))
            phi_2[a, b] = pred_2[a] @ pred_1[b] / (np.linalg.norm(pred_2[a]) * np.linalg.norm(pred_1[b]))
    p1 = np.exp(phi_1) / np.exp(phi_1).sum(axis=1, keepdims=True)
    p2 = np.exp(phi_2) / np.exp(phi_2).sum(axis=1, keepdims=True)
    if reverse:
        p1, p2 = p2, p1
    return float(np.mean(np.sum(p1 * np.log(p1 / p2), axis=1)))


def test_invariance_loss_closed_form():
    # phi_1 = [[1, 1], [0, 0]] -> p1 uniform; phi_2 = [[1, 0], [1, 0]] -> p2 = [e, 1] / (e + 1) on each row.
    pred_1 = th.tensor([[1.0, 0.0], [0.0, 1.0]])
    pred_2 = th.tensor([[2.0, 0.0], [0.5, 0.0]])
    expected = math.log(1 + math.e) - math.log(2) - 0.5
    assert invariance_loss(pred_1, pred_2).item() == pytest.approx(expected, abs=1e-6)


def test_invariance_loss_matches_numpy_and_direction():
    gen = th.Generator().manual_seed(0)
    pred_1, pred_2 = th.randn(6, 3, generator=gen, dtype=th.float64), th.randn(6, 3, generator=gen, dtype=th.float64)
    forward = numpy_invariance_loss(pred_1.numpy(), pred_2.numpy())
    backward = numpy_invariance_loss(pred_1.numpy(), pred_2.numpy(), reverse=True)
    assert abs(forward - backward) > 1e-3 * abs(forward)  # the two directions are distinguishable here
    assert invariance_loss(pred_1, pred_2).item() == pytest.approx(forward, rel=1e-9)
    assert invariance_loss(pred_1, pred_2).item() != pytest.approx(backward, rel=1e-6)
    assert forward > 0


def test_invariance_loss_zero_when_identical_and_batched():
    pred = th.randn(3, 8, 5, generator=th.Generator().manual_seed(1))
    assert abs(invariance_loss(pred, pred.clone()).item()) < 1e-7
    other = th.randn(3, 8, 5, generator=th.Generator().manual_seed(2))
    per_step = [invariance_loss(pred[t], other[t]).item() for t in range(3)]
    assert invariance_loss(pred, other).item() == pytest.approx(np.mean(per_step), rel=1e-5)
    assert min(per_step) > 0


def test_invariance_loss_gradients_reach_first_side_only():
    gen = th.Generator().manual_seed(3)
    pred_1 = th.randn(5, 4, generator=gen, requires_grad=True)
    pred_2 = th.randn(5, 4, generator=gen, requires_grad=True)
    invariance_loss(pred_1, pred_2).backward()
    assert pred_2.grad is None or th.all(pred_2.grad == 0)
    assert pred_1.grad is not None and pred_1.grad.abs().sum() > 0


def test_variable_critic_input():
    z = th.arange(2 * 3 * 4, dtype=th.float32).reshape(2, 3, 4)
    inputs = variable_critic_input(z, 2)
    assert inputs.shape == (2, 3, 5)
    assert th.equal(inputs[..., 0], z[..., 2])
    assert th.equal(inputs[..., 1:], th.tensor([0.0, 0.0, 1.0, 0.0]).expand(2, 3, 4))


# ---------------------------------------------------------------------- the trainer on a known linear system


def linear_system(seed: int = 0):
    """``x' = A x + B u`` with small random ``A``, ``B``, and a ``sample`` that draws fresh windows of it."""
    gen = th.Generator().manual_seed(seed)
    a_matrix = 0.5 * th.randn(OBS_DIM, OBS_DIM, generator=gen) / OBS_DIM**0.5
    b_matrix = 0.5 * th.randn(OBS_DIM, ACTION_DIM, generator=gen) / ACTION_DIM**0.5

    def sample(batch_size: int, generator: th.Generator | None = None) -> TransitionWindows:
        states = [th.randn(batch_size, OBS_DIM, generator=generator)]
        actions = 2 * th.rand(WINDOW, batch_size, ACTION_DIM, generator=generator) - 1
        for t in range(WINDOW):
            states.append(states[-1] @ a_matrix.T + actions[t] @ b_matrix.T)
        zeros = th.zeros(WINDOW, batch_size)
        return TransitionWindows(th.stack(states), actions, zeros, zeros)

    return sample


def make_invariant(literal: bool = True, **kwargs) -> InvariantModelTrainer:
    """A tiny invariant trainer, by default with the pseudocode's options (one random model and variable per update)."""
    cls = LiteralInvariantModelTrainer if literal else InvariantModelTrainer
    trainer = cls(dynamics_kwargs=TINY_DYNAMICS, critic_hidden=(16,), batch_size=32, **kwargs)
    trainer.setup(OBS_DIM, ACTION_DIM)
    return trainer


def parameters_of(module: th.nn.Module) -> list[th.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def same(before: list[th.Tensor], module: th.nn.Module) -> bool:
    return all(th.equal(b, p) for b, p in zip(before, module.parameters()))


def seed_choosing(draw: int) -> int:
    """A torch seed whose first ``randint(2)`` is ``draw`` (0 picks f, 1 picks h)."""
    for seed in range(100):
        th.manual_seed(seed)
        if th.randint(2, ()).item() == draw:
            return seed
    raise AssertionError("no such seed")


@pytest.mark.parametrize("chosen", ["f", "h"])
def test_update_steps_the_chosen_model_and_critic_only(chosen):
    sample = linear_system()
    trainer = make_invariant()
    seed = seed_choosing(0 if chosen == "f" else 1)
    models = {"f": trainer.model_f, "h": trainer.model_h}
    before = {name: parameters_of(model) for name, model in models.items()}
    critic_before = parameters_of(trainer.critic)
    th.manual_seed(seed)
    metrics = trainer.update(sample)
    other = "h" if chosen == "f" else "f"
    assert same(before[other], models[other])
    assert not same(before[chosen], models[chosen])
    assert not same(critic_before, trainer.critic)
    assert metrics["model_loss"] == metrics[f"model_loss_{chosen}"]
    diagnostics = {"invariance_grad_ratio", "invariance_raw_grad_ratio", "invariance_weight", "critic_similarity_spread"}
    diagnostics |= {"invariance_weight_min", "invariance_weight_max"}
    assert (
        set(metrics) == {"model_loss", "model_loss_f", "model_loss_h", "invariance_loss", "model_disagreement"} | diagnostics
    )
    assert all(np.isfinite(v) for v in metrics.values()) and metrics["model_disagreement"] > 0


def test_models_start_independent_and_each_sees_its_own_minibatches():
    trainer = make_invariant()
    assert not same(parameters_of(trainer.model_f), trainer.model_h)
    seen = []
    sample = linear_system()

    def recording_sample(batch_size: int) -> TransitionWindows:
        seen.append(batch_size)
        return sample(batch_size)

    th.manual_seed(0)
    for _ in range(4):
        trainer.update(recording_sample)
    assert seen == [32] * 4  # one fresh minibatch per update, for the chosen model


def test_critic_input_sizes_and_invariance_steps():
    per_variable, per_state = make_invariant(), make_invariant(invariance="per_state")
    assert per_variable.critic[0].in_features == 1 + OBS_DIM
    assert per_state.critic[0].in_features == OBS_DIM
    assert per_variable.critic[-1].out_features == 128
    z = th.randn(WINDOW, 7, OBS_DIM)
    assert per_variable.critic_inputs(z, 1).shape == (WINDOW, 7, 1 + OBS_DIM)
    assert th.equal(per_state.critic_inputs(z, 1), z)
    for steps, expected in (("all", z), ("first", z[:1]), ("last", z[-1:])):
        trainer = make_invariant(invariance_steps=steps)
        assert th.equal(trainer.invariance_window(z), expected)
        th.manual_seed(0)
        assert np.isfinite(trainer.update(linear_system())["invariance_loss"])
    th.manual_seed(0)
    assert np.isfinite(per_state.update(linear_system())["invariance_loss"])


def test_options_are_checked_and_rollout_model_chosen():
    for bad in (dict(invariance="per_dim"), dict(invariance_steps="middle"), dict(rollout_model="g")):
        with pytest.raises(ValueError):
            InvariantModelTrainer(**bad)
    trainer = make_invariant(rollout_model="h")
    assert trainer.rollout_model is trainer.model_h
    assert TRAINERS["invariant"] is InvariantModelTrainer
    assert isinstance(make_trainer("invariant"), InvariantModelTrainer)
    assert set(trainer.dynamics_models()) == {"model_f", "model_h"}


def test_non_finite_loss_skips_update():
    trainer = make_invariant()
    sample = linear_system()

    def broken(batch_size: int) -> TransitionWindows:
        windows = sample(batch_size)
        windows.observations[1:] = float("nan")
        return windows

    before = [parameters_of(m) for m in (trainer.model_f, trainer.model_h, trainer.critic)]
    with pytest.warns(RuntimeWarning, match="skipped"):
        trainer.update(broken)
    assert trainer.skipped_updates == 1
    assert all(same(b, m) for b, m in zip(before, (trainer.model_f, trainer.model_h, trainer.critic)))


def test_fits_linear_system_like_mle():
    sample = linear_system()
    test = sample(1000, th.Generator().manual_seed(1))

    def error(model: RecurrentDynamics) -> float:
        with th.no_grad():
            predicted = model.rollout(test.observations[0], WINDOW, actions=test.actions).states[1:]
        return multistep_mse(predicted, test.observations[1:]).item()

    common = dict(dynamics_kwargs=TINY_DYNAMICS, batch_size=64, learning_rate=3e-3)
    th.manual_seed(0)
    mle = MLEModelTrainer(**common)
    mle.setup(OBS_DIM, ACTION_DIM)
    for _ in range(250):
        mle.update(sample)
    th.manual_seed(0)
    invariant = InvariantModelTrainer(critic_hidden=(16,), **common)
    invariant.setup(OBS_DIM, ACTION_DIM)
    for _ in range(500):  # each model is stepped about half the time
        invariant.update(sample)
    no_change = multistep_mse(test.observations[:1].expand(WINDOW, -1, -1), test.observations[1:]).item()
    mle_error = error(mle.model)
    for model in (invariant.model_f, invariant.model_h):
        assert error(model) < 0.02 * no_change
        assert error(model) < 2.0 * mle_error


def test_state_dict_round_trip():
    sample = linear_system()
    th.manual_seed(0)
    trainer = make_invariant()
    for _ in range(5):
        trainer.update(sample)
    th.manual_seed(123)
    fresh = make_invariant()
    fresh.load_state_dict(trainer.state_dict())
    windows = sample(16, th.Generator().manual_seed(5))
    for name in ("model_f", "model_h"):
        original, loaded = getattr(trainer, name), getattr(fresh, name)
        with th.no_grad():
            a = original.rollout(windows.observations[0], WINDOW, actions=windows.actions).states
            b = loaded.rollout(windows.observations[0], WINDOW, actions=windows.actions).states
        assert th.equal(a, b)
    assert same(parameters_of(trainer.critic), fresh.critic)
    assert_optimizers_equal(trainer.optimizer, fresh.optimizer)


def assert_optimizers_equal(first: th.optim.Optimizer, second: th.optim.Optimizer) -> None:
    a, b = first.state_dict(), second.state_dict()
    assert a["param_groups"] == b["param_groups"] and set(a["state"]) == set(b["state"])
    for key, state in a["state"].items():
        for name, value in state.items():
            assert th.equal(th.as_tensor(value), th.as_tensor(b["state"][key][name]))


# ---------------------------------------------------------------------- with SACSVG


class OneStepTrainer(ModelTrainer):
    """A user's own trainer: one model fit on the first transition of each window only."""

    def _build(self) -> None:
        self.net = self.make_dynamics()
        self.net_optimizer = self.make_optimizer(self.net.parameters())

    @property
    def rollout_model(self) -> RecurrentDynamics:
        return self.net

    def components(self):
        return {"net": self.net, "net_optimizer": self.net_optimizer}

    def update(self, sample):
        windows = sample(self.batch_size)
        first = self.net.rollout(windows.observations[0], 1, actions=windows.actions[:1]).states[1]
        loss = ((first - windows.observations[1]) ** 2).mean()
        self.optimizer_step(loss, self.net_optimizer, list(self.net.parameters()))
        return {"one_step_loss": loss.item()}


SMALL_SACSVG = dict(
    policy_kwargs=dict(net_arch=[32, 32]),
    batch_size=32,
    buffer_size=1000,
    model_batch_size=16,
    model_gradient_steps=1,
    dynamics_kwargs=TINY_DYNAMICS,
    reward_net_arch=(32,),
    termination_net_arch=(32,),
    learning_starts=50,
    seed=0,
)


def logged_columns(path) -> dict[str, list[str]]:
    with open(path / "progress.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {key: [row[key] for row in rows if row.get(key)] for key in rows[0]}


def test_custom_trainer_class_trains_and_logs(tmp_path):
    model = SACSVG("Pendulum-v1", model_trainer=OneStepTrainer, **{**SMALL_SACSVG, "learning_starts": 100})
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300, log_interval=1)
    assert isinstance(model.model_trainer, OneStepTrainer)
    losses = [float(v) for v in logged_columns(tmp_path)["train/one_step_loss"]]
    assert losses and all(np.isfinite(losses))


def test_invariant_sac_svg_humanoid_learn_save_load(tmp_path):
    model = InvariantSACSVG("Humanoid-v4", model_trainer_kwargs=dict(critic_hidden=(16,)), **SMALL_SACSVG)
    assert isinstance(model.model_trainer, InvariantModelTrainer)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(150, log_interval=1)
    columns = logged_columns(tmp_path)
    for key in ("invariance_loss", "model_loss", "model_loss_f", "model_loss_h", "model_disagreement"):
        assert columns[f"train/{key}"] and all(np.isfinite(float(v)) for v in columns[f"train/{key}"]), key

    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = InvariantSACSVG.load(tmp_path / "model.zip", env=gym.make("Humanoid-v4"))
    trainer, loaded_trainer = model.model_trainer, loaded.model_trainer
    assert isinstance(loaded_trainer, InvariantModelTrainer)
    for name in ("model_f", "model_h", "critic"):
        original, restored = trainer.components()[name].state_dict(), loaded_trainer.components()[name].state_dict()
        assert all(th.equal(original[key], restored[key]) for key in original), name
    assert_optimizers_equal(trainer.optimizer, loaded_trainer.optimizer)
    x0 = th.randn(8, trainer.obs_dim, generator=th.Generator().manual_seed(0))
    actions = th.rand(WINDOW, 8, trainer.action_dim, generator=th.Generator().manual_seed(1)) * 2 - 1
    for name in ("model_f", "model_h"):
        with th.no_grad():
            a = getattr(trainer, name).rollout(x0, WINDOW, actions=actions).states
            b = getattr(loaded_trainer, name).rollout(x0, WINDOW, actions=actions).states
        assert th.equal(a, b), name

    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded.num_timesteps == 250
    assert not same(parameters_of(trainer.critic), loaded_trainer.critic)


# ---------------------------------------------------------------------- InvariantSACSVG's constructor


def test_horizon_0_warns_only_about_the_trainer_options_the_user_passed(recwarn):
    # the preset sizes the invariant trainer's critic: the user passed none of it, so nothing is "not used"
    model = InvariantSACSVG("Pendulum-v1", horizon=0, buffer_size=1000, device="cpu")
    assert model.model_trainer is None
    assert not [w for w in recwarn if "not used" in str(w.message)]
    with pytest.warns(UserWarning, match=r"model_trainer_kwargs \['invariance_weight'\] are not used"):
        InvariantSACSVG(
            "Pendulum-v1", horizon=0, model_trainer_kwargs=dict(invariance_weight=2.0), buffer_size=1000, device="cpu"
        )
    # an explicit value equal to the preset's is still the user's
    with pytest.warns(UserWarning, match=r"\['critic_hidden'\] are not used"):
        InvariantSACSVG("Pendulum-v1", horizon=0, model_trainer_kwargs=dict(critic_hidden=(512,)), buffer_size=1000)


def test_default_trainer_is_a_default_only():
    names = list(inspect.signature(InvariantSACSVG.__init__).parameters)
    assert names == list(inspect.signature(SACSVG.__init__).parameters)
    # model_trainer given positionally (after every earlier argument) wins over the subclass's default
    tiny, parameters = tiny_sac_svg_kwargs(), inspect.signature(SACSVG.__init__).parameters
    positional = [tiny.pop(name, parameters[name].default) for name in names[3 : names.index("model_trainer")]]
    model = InvariantSACSVG("MlpPolicy", "Pendulum-v1", *positional, "mle", **tiny)
    assert type(model.model_trainer) is MLEModelTrainer
    assert type(InvariantSACSVG("Pendulum-v1", **tiny_sac_svg_kwargs()).model_trainer) is InvariantModelTrainer
