"""The actor objective against a toy world model whose value expansion is computed by hand."""

import pytest
import torch as th

from sb3_invariant_mbrl.algorithms.value_expansion import sac_actor_loss, value_expansion
from sb3_invariant_mbrl.learned_world_model import WorldModel
from sb3_invariant_mbrl.trainers import ModelTrainer
from sb3_invariant_mbrl.world_model.dynamics import DynamicsModel

CONTINUATION = 0.9


class AddActionDynamics(DynamicsModel):
    """x_{t+1} = x_t + u_t (in the model's normalized space), no hidden state."""

    obs_dim = action_dim = 1

    def initial_hidden(self, batch_size):
        return th.zeros(0)

    def step(self, states, actions, hidden):
        return states + actions, hidden


class ToyTrainer(ModelTrainer):
    """A trainer whose only model is :class:`AddActionDynamics` (nothing to fit)."""

    def _build(self):
        self.model = AddActionDynamics()

    def update(self, sample):
        return {}

    @property
    def rollout_model(self):
        return self.model

    def components(self):
        return {"model": self.model}


def toy_world_model(observations: list[float] | None = None, trainer: ModelTrainer | None = None) -> WorldModel:
    """
    The toy dynamics (``trainer``'s, by default :class:`ToyTrainer`'s), reward ``x + u`` and continuation 0.9 (exact
    linear heads), on normalized states; the normalizer is the identity unless ``observations`` give it statistics.
    """
    world_model = WorldModel(
        trainer or ToyTrainer(), 1, 1, reward_net_arch=(), termination_net_arch=(), obs_std_bounds=(0.0, 100.0)
    )
    with th.no_grad():
        reward, termination = world_model.reward_model.net[0], world_model.termination_model.net[0]
        reward.weight.fill_(1.0), reward.bias.zero_()
        termination.weight.zero_(), termination.bias.fill_(-float(th.logit(th.tensor(CONTINUATION))))
    if observations is not None:
        world_model.observe(th.tensor(observations).reshape(-1, 1))
    return world_model


def constant_policy(observations):
    batch = observations.shape[0]
    return th.full((batch, 1), 0.5), th.full((batch,), -2.0)


def toy_loss(x0: th.Tensor, horizon: int, gamma: float = 0.5, alpha: float = 0.1, **kwargs) -> th.Tensor:
    arguments = dict(actor=constant_policy, critic_value=lambda x, u: 10.0 * x.sum(-1), world_model=toy_world_model())
    arguments.update(kwargs)
    return value_expansion(
        x0=x0,
        first_action=th.full((x0.shape[0], 1), 0.5),
        first_log_prob=th.full((x0.shape[0],), -1.0),
        horizon=horizon,
        alpha=th.tensor(alpha),
        gamma=gamma,
        **arguments,
    ).loss


def test_value_expansion_matches_hand_computation_for_horizon_3():
    # t=0: w=1,    R = x0 + u0 = 1.5,        entropy -0.1 * -1 = +0.1  -> 1.6
    # t=1: w=0.9,  R = x1 + u1 = 2.0,        entropy +0.2, gamma 0.5   -> 0.5 * (1.8 + 0.2) = 1.0
    # t=2: w=0.81, R = Q(x2) = 10 * 2.0 = 20, entropy +0.2, gamma^2    -> 0.25 * (16.2 + 0.2) = 4.1
    x0 = th.tensor([[1.0]], requires_grad=True)
    loss = toy_loss(x0, horizon=3)
    assert loss.item() == pytest.approx(-(1.6 + 1.0 + 4.1) / 3)
    # dJ/dx0 through the predicted states: 1 + gamma * 0.9 + gamma^2 * 0.81 * 10
    loss.backward()
    assert x0.grad.item() == pytest.approx(-(1 + 0.45 + 2.025) / 3)


def test_value_expansion_with_horizon_2_ends_on_the_critic_after_one_model_step():
    # t=0: 1.6 as above; t=1: Q(x1) = 15, w = 0.9, entropy +0.2 -> 0.5 * (13.5 + 0.2)
    assert toy_loss(th.tensor([[1.0]]), horizon=2).item() == pytest.approx(-(1.6 + 6.85) / 2)


def test_value_expansion_with_horizon_1_is_sac_actor_loss():
    x0 = th.tensor([[1.0], [2.0]])
    expected = sac_actor_loss(th.full((2,), -1.0), 10.0 * x0.sum(-1), th.tensor(0.1))
    assert toy_loss(x0, horizon=1).item() == pytest.approx(expected.item())


def test_value_expansion_rejects_horizon_0():
    with pytest.raises(ValueError, match="at least 1"):
        toy_loss(th.tensor([[1.0]]), horizon=0)


def test_the_actor_and_the_critic_see_observations_and_the_heads_normalized_states():
    # statistics mean 5, std 2: the real x0 = 7 is 1 in the model's space, where the model adds u = 0.5 per step;
    # the predicted states 1.5 and 2 are the observations 8 and 9
    world_model = toy_world_model([3.0, 7.0])
    seen: dict[str, list[float]] = {"actor": [], "critic": [], "reward": []}

    def actor(observations):
        seen["actor"].append(observations.item())
        return constant_policy(observations)

    def critic_value(observations, actions):
        seen["critic"].append(observations.item())
        return 10.0 * observations.sum(-1)

    world_model.reward_model.register_forward_pre_hook(
        lambda head, inputs: seen["reward"].extend(inputs[0].reshape(-1).tolist())
    )
    loss = toy_loss(
        th.tensor([[7.0]]), horizon=3, gamma=1.0, alpha=0.0, actor=actor, critic_value=critic_value, world_model=world_model
    )
    assert seen == {"actor": [8.0, 9.0], "critic": [9.0], "reward": [1.0, 1.5]}
    # J = R(x0) + 0.9 R(x1) + 0.81 Q(9): (1 + 0.5) + 0.9 (1.5 + 0.5) + 0.81 * 90
    assert loss.item() == pytest.approx(-(1.5 + 0.9 * 2.0 + 0.81 * 90.0) / 3)


def test_predict_rolls_open_loop_in_the_models_space_and_answers_in_observation_units():
    # mean 5, std 2: the observations 7 and 5 are 1 and 0 to the model, which adds each action there
    world_model = toy_world_model([3.0, 7.0])
    actions = th.tensor([[[0.5], [1.0]], [[-1.0], [0.25]]])  # (2 steps, 2 states, 1)
    predicted = world_model.predict(th.tensor([[7.0], [5.0]]), actions)
    th.testing.assert_close(predicted.squeeze(-1), th.tensor([[7.0, 5.0], [8.0, 7.0], [6.0, 7.5]]))
