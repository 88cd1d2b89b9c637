"""The actor objective against a toy world model whose value expansion is computed by hand."""

import pytest
import torch as th

from sb3_invariant_mbrl.algorithms.value_expansion import sac_actor_loss, value_expansion_loss
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics


class AddActionDynamics(RecurrentDynamics):
    """x_{t+1} = x_t + u_t, no hidden state that matters."""

    def __init__(self) -> None:
        super().__init__(obs_dim=1, action_dim=1, encoder_hidden=(), latent_dim=1, gru_hidden=1, gru_layers=1)

    def step(self, states, actions, hidden):
        return states + actions, hidden


def constant_policy(states):
    batch = states.shape[0]
    return th.full((batch, 1), 0.5), th.full((batch,), -2.0)


def toy_loss(x0: th.Tensor, horizon: int, gamma: float = 0.5, alpha: float = 0.1) -> th.Tensor:
    return value_expansion_loss(
        x0=x0,
        first_action=th.full((x0.shape[0], 1), 0.5),
        first_log_prob=th.full((x0.shape[0],), -1.0),
        horizon=horizon,
        policy=constant_policy,
        dynamics=AddActionDynamics(),
        reward_fn=lambda x, u: x.sum(-1) + u.sum(-1),
        continuation_fn=lambda x, u: th.full((x.shape[0],), 0.9),
        terminal_value_fn=lambda x, u: 10.0 * x.sum(-1),
        alpha=th.tensor(alpha),
        gamma=gamma,
    )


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
