"""
Each phase of ``SACSVG.train()`` against numbers computed by hand, on a batch with terminal transitions,
and training on an env that really terminates (Pendulum never does).

The hand checks compute each loss from its formula, on a fixed batch, with the networks' own forward passes
and the actor's samples replayed from the same torch seed; where a rollout through the model would enter,
the networks are made constant (last layer zero, bias set). Learning rates are 0, so no step changes a
network between the phases of the one gradient step checked.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch import nn

from sb3_invariant_mbrl import SACSVG
from tests.conftest import tiny_sac_svg_kwargs

GAMMA, TAU = 0.9, 0.005
CRITIC, TARGET = (1.0, 3.0), (-2.0, 4.0)  # constant Q1, Q2 of the online and the target critic
REWARD, TERMINATION_LOGIT = 0.7, 1.5  # constant predictions of the reward and termination models
SEED = 7


class CountdownEnv(gym.Env):
    """
    ``obs = [steps left / EPISODE, 1]``, reward 1 per step; the episode terminates (a true termination, not a
    time limit) after ``EPISODE`` steps whatever the actions.
    """

    EPISODE = 5
    observation_space = spaces.Box(-1.0, 2.0, shape=(2,), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.left = self.EPISODE
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        return np.array([self.left / self.EPISODE, 1.0], dtype=np.float32)

    def step(self, action):
        self.left -= 1
        return self._obs(), 1.0, self.left == 0, False, {}


def last_linear(module: nn.Module) -> nn.Linear:
    return [m for m in module.modules() if isinstance(m, nn.Linear)][-1]


def set_output(module: nn.Module, bias: float, constant: bool) -> None:
    """Set the last layer's bias; with ``constant`` also zero its weights, so the output is ``bias`` everywhere."""
    layer = last_linear(module)
    with th.no_grad():
        layer.bias.fill_(bias)
        if constant:
            layer.weight.zero_()


def fixed_batch() -> ReplayBufferSamples:
    """Four transitions, the second one terminal."""
    rng = np.random.default_rng(0)

    def tensor(array) -> th.Tensor:
        return th.as_tensor(np.asarray(array, dtype=np.float32))

    return ReplayBufferSamples(
        observations=tensor(rng.uniform(-1, 1, (4, 2))),
        actions=tensor(rng.uniform(-1, 1, (4, 1))),
        next_observations=tensor(rng.uniform(-1, 1, (4, 2))),
        dones=tensor([[0.0], [1.0], [0.0], [0.0]]),
        rewards=tensor([[1.0], [2.0], [-1.0], [0.5]]),
    )


def prepared_model(
    constant_critics: bool = False, constant_heads: bool = False, **overrides
) -> tuple[SACSVG, ReplayBufferSamples]:
    """
    A tiny SACSVG on the countdown env with a fixed batch. Q1 and Q2 (of the online and of the target critic)
    are offset by the biases ``CRITIC`` and ``TARGET`` so that min and max differ on every input; the
    constants make them (and the heads) input-independent. SAC-SVG's literal expansion (``expansion_trust=None``):
    the hand computations are of ``J_H`` (``"in_range"`` would cut most rollouts: after 20 steps of data, 75% of the
    toy model's predicted states lie beyond 5 running std).
    """
    kwargs = dict(
        learning_rate=0.0,
        gamma=GAMMA,
        tau=TAU,
        model_gradient_steps=0,
        learning_starts=10,
        value_expansion_starts=10**6,
        expansion_trust=None,
    )
    model = SACSVG(CountdownEnv(), **tiny_sac_svg_kwargs(**{**kwargs, **overrides}))
    model.learn(20)  # fills the buffer and the running normalizer a little; no gradient step
    for critic, values in ((model.critic, CRITIC), (model.critic_target, TARGET)):
        for q_net, value in zip(critic.q_networks, values):
            set_output(q_net, value, constant_critics)
    set_output(model.world_model.reward_model, REWARD, constant_heads)
    set_output(model.world_model.termination_model, TERMINATION_LOGIT, constant_heads)
    batch = fixed_batch()
    model.replay_buffer.sample = lambda batch_size, env=None: batch  # type: ignore[method-assign]
    return model, batch


def replayed_actions(model: SACSVG, batch: ReplayBufferSamples) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """``u_0, log pi(u_0|x_0), u', log pi(u'|x')`` as train() draws them after ``th.manual_seed(SEED)``."""
    th.manual_seed(SEED)
    with th.no_grad():
        first, first_log_prob = model.actor.action_log_prob(batch.observations)
        following, following_log_prob = model.actor.action_log_prob(batch.next_observations)
    return first, first_log_prob.reshape(-1, 1), following, following_log_prob.reshape(-1, 1)


def q_values(critic, observations: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    with th.no_grad():
        return critic(observations, actions)


def train_once(model: SACSVG) -> dict:
    th.manual_seed(SEED)
    model.train(gradient_steps=1, batch_size=4)
    return dict(model.logger.name_to_value)


def test_critic_actor_and_temperature_phases_match_hand_computation():
    model, batch = prepared_model()
    first_action, first_log_prob, next_action, next_log_prob = replayed_actions(model, batch)
    q1, q2 = q_values(model.critic, batch.observations, batch.actions)
    q1_pi, q2_pi = q_values(model.critic, batch.observations, first_action)
    target1, target2 = q_values(model.critic_target, batch.next_observations, next_action)
    assert (q2_pi > q1_pi).all() and (target2 > target1).all()  # min and max differ everywhere
    alpha = th.exp(model.log_ent_coef).item()
    assert alpha == pytest.approx(0.1)
    logged = train_once(model)

    # critic: y = r + (1 - terminated) * gamma * (min of the TARGET critic at (x', u') - alpha * log pi(u'|x'))
    y = batch.rewards + (1 - batch.dones) * GAMMA * (target1 - alpha * next_log_prob)
    assert y[1].item() == 2.0  # the terminal transition does not bootstrap
    expected_critic = 0.5 * (((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean())
    assert logged["train/critic_loss"] == pytest.approx(expected_critic.item(), rel=1e-5)
    # actor (plain SAC loss before value expansion): mean(alpha * log pi - min of the ONLINE critic at (x, u_0))
    assert logged["train/actor_loss"] == pytest.approx((alpha * first_log_prob - q1_pi).mean().item(), rel=1e-5)
    # temperature: SB3's -(log alpha * (log pi + target entropy)), target entropy -dim(A) = -1
    expected_temperature = -(np.log(alpha) * (first_log_prob + model.target_entropy)).mean().item()
    assert model.target_entropy == -1.0
    assert logged["train/ent_coef_loss"] == pytest.approx(expected_temperature, rel=1e-5)
    assert logged["train/value_expansion"] == 0.0


def test_reward_termination_and_target_phases_match_hand_computation():
    model, batch = prepared_model()
    target_before = [p.detach().clone() for p in model.critic_target.parameters()]
    states = model.obs_normalizer.normalize(batch.observations)  # the heads see normalized states
    assert not th.allclose(states, batch.observations)
    with th.no_grad():
        predicted_reward = model.world_model.reward_model(states, batch.actions).numpy()
        logits = model.world_model.termination_model(states, batch.actions).numpy()
    logged = train_once(model)
    rewards, labels = batch.rewards.numpy().ravel(), batch.dones.numpy().ravel()
    assert logged["train/reward_loss"] == pytest.approx(np.mean((predicted_reward - rewards) ** 2), rel=1e-5)
    # weighted BCE on the termination logit: pos_weight = #not terminated / #terminated = 3
    p = 1 / (1 + np.exp(-logits))
    expected = np.mean(-(3 * labels * np.log(p) + (1 - labels) * np.log(1 - p)))
    assert logged["train/termination_loss"] == pytest.approx(expected, rel=1e-5)
    # target: one Polyak step toward the (unchanged, learning rate 0) online critic
    for before, after, online in zip(target_before, model.critic_target.parameters(), model.critic.parameters()):
        th.testing.assert_close(after, (1 - TAU) * before + TAU * online)


def test_value_expansion_over_several_model_steps_matches_hand_computation():
    # alpha = 0 and input-independent networks: J depends on the constants only, whatever the rollout
    horizon = 3
    model, _ = prepared_model(
        constant_critics=True, constant_heads=True, horizon=horizon, value_expansion_starts=0, ent_coef=0.0
    )
    logged = train_once(model)
    assert logged["train/value_expansion"] == 1.0
    continuation = 1 / (1 + np.exp(TERMINATION_LOGIT))  # P(not terminated) = sigmoid(-logit)
    # J = sum_{t<H-1} gamma^t w_t REWARD + gamma^(H-1) w_(H-1) min(ONLINE critic), w_t = continuation^t
    rewards = sum(GAMMA**t * continuation**t * REWARD for t in range(horizon - 1))
    terminal = GAMMA ** (horizon - 1) * continuation ** (horizon - 1) * min(CRITIC)
    assert logged["train/actor_loss"] == pytest.approx(-(rewards + terminal) / horizon, rel=1e-5)


def test_value_expansion_of_one_model_step_matches_hand_computation():
    # H = 2: J = r(x_0, u_0) + gamma * P(not terminated | x_0, u_0) * min(Q1, Q2)(x_1, u_1), the critics
    # constant (online 1 and 3, target -2 and 4), the heads input-dependent, alpha = 0
    model, batch = prepared_model(constant_critics=True, horizon=2, value_expansion_starts=0, ent_coef=0.0)
    first_action, *_ = replayed_actions(model, batch)
    states = model.obs_normalizer.normalize(batch.observations)
    with th.no_grad():
        reward = model.world_model.reward_model(states, first_action).numpy()
        continuation = 1 / (1 + np.exp(model.world_model.termination_model(states, first_action).numpy()))
    logged = train_once(model)
    expected = -np.mean(reward + GAMMA * continuation * min(CRITIC)) / 2
    assert logged["train/actor_loss"] == pytest.approx(expected, rel=1e-5)


def test_value_expansion_feeds_the_actor_and_critic_observations_of_the_predicted_state():
    # H = 2 with every network input-dependent (alpha = 0): J = r(x_0, u_0) + gamma * c(x_0, u_0) * min Q(o_1, u_1),
    # where o_1 is the model's predicted state de-normalized and u_1 ~ pi(.|o_1): an actor or critic fed the
    # normalized state (normalized a second time by its input layer) gets other values
    model, batch = prepared_model(horizon=2, value_expansion_starts=0, ent_coef=0.0)
    world_model = model.world_model
    first_action, *_ = replayed_actions(model, batch)  # u_0, then the critic step's draw at x'
    with th.no_grad():
        states = world_model.normalize(batch.observations)
        predicted = world_model.dynamics.rollout(states, 1, actions=first_action.unsqueeze(0)).states[1]
        observations = world_model.denormalize(predicted)
        assert not th.allclose(observations, predicted, atol=0.1)  # the two spaces differ here
        next_action, _ = model.actor.action_log_prob(observations)  # u_1: the next draw after th.manual_seed(SEED)
        reward = world_model.reward_model(states, first_action)
        continuation = th.sigmoid(-world_model.termination_model(states, first_action))
        q_value = th.min(*model.critic(observations, next_action)).reshape(-1)
    logged = train_once(model)
    expected = -(reward + GAMMA * continuation * q_value).mean().item() / 2
    assert logged["train/actor_loss"] == pytest.approx(expected, rel=1e-5)


def test_a_terminating_env_gives_termination_labels_and_terminal_values_that_stop_bootstrapping():
    env_steps = CountdownEnv.EPISODE
    model = SACSVG(
        CountdownEnv(),
        **tiny_sac_svg_kwargs(
            gamma=0.5, learning_rate=3e-3, model_learning_rate=3e-3, learning_starts=50, value_expansion_starts=200
        ),
    )
    model.learn(400)
    buffer = model.replay_buffer
    rows = slice(0, buffer.pos)
    np.testing.assert_array_equal(buffer.dones[rows, 0], (np.arange(buffer.pos) + 1) % env_steps == 0)
    assert not buffer.timeouts[rows].any(), "true terminations, not time limits"
    assert model.logger.name_to_value["train/value_expansion"] == 1.0

    states = th.tensor([[left / env_steps, 1.0] for left in range(env_steps, 0, -1)])  # 5 .. 1 steps left
    actions = th.zeros(env_steps, 1)
    with th.no_grad():
        q = th.min(*model.critic(states, actions)).squeeze(-1).numpy()
        normalized = model.obs_normalizer.normalize(states)
        termination = th.sigmoid(model.world_model.termination_model(normalized, actions)).numpy()
    # the last step's value is its reward alone: a critic that bootstrapped through the end would exceed it
    assert q[-1] == pytest.approx(1.0, abs=0.15)
    assert q[0] > q[-1] + 0.25  # earlier steps add (discounted) future rewards
    assert termination[-1] > 0.8 and termination[:-1].max() < 0.3


class NaNRewardOnce(gym.Wrapper):
    """Pendulum whose reward at one step is NaN."""

    def __init__(self, at_step: int) -> None:
        super().__init__(gym.make("Pendulum-v1"))
        self.at_step, self.steps = at_step, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        return obs, float("nan") if self.steps == self.at_step else reward, terminated, truncated, info


@pytest.mark.filterwarnings("ignore:SACSVG. skipped a reward_termination update")  # counted below
def test_a_nan_reward_skips_the_steps_it_would_poison_and_leaves_every_weight_finite():
    model = SACSVG(NaNRewardOnce(at_step=120), **tiny_sac_svg_kwargs(learning_starts=100, value_expansion_starts=150))
    with pytest.warns(RuntimeWarning, match="skipped a critic update because of a non-finite loss"):
        model.learn(300)
    assert np.isnan(model.replay_buffer.rewards[119, 0])
    networks = [
        model.policy,
        model.world_model.reward_model,
        model.world_model.termination_model,
        *model.model_trainer.components().values(),
    ]
    for network in networks:
        if isinstance(network, nn.Module):
            for name, parameter in network.named_parameters():
                assert th.isfinite(parameter).all(), name
    assert th.isfinite(model.log_ent_coef).all()
    skipped = model.skipped_updates
    assert skipped["critic"] > 0 and skipped["reward_termination"] == skipped["critic"]  # the same batches
    assert skipped["actor"] == skipped["temperature"] == 0
    assert model.logger.name_to_value["train/critic_skipped_updates"] == skipped["critic"]
