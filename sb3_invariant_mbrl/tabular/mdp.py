"""The linear MDP of the paper's appendix "Linear MDP" and its data-collecting policies."""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Transitions:
    """
    A batch of transitions ``(x_t, a_t, x_{t+1})``, stored episode after episode.

    :param states: Integer states, shape ``(n, n_vars)``.
    :param actions: Integer action values, shape ``(n,)``.
    :param next_states: Integer next states, shape ``(n, n_vars)``.
    """

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray

    def __len__(self) -> int:
        return len(self.actions)

    def head(self, n: int) -> "Transitions":
        """
        The first ``n`` transitions (whole episodes first, as they were collected).

        :param n: Number of transitions to keep.
        :return: A view on the first ``n`` transitions.
        """
        return Transitions(self.states[:n], self.actions[:n], self.next_states[:n])

    @staticmethod
    def concatenate(batches: Sequence["Transitions"]) -> "Transitions":
        """
        Pool several batches (e.g. one per environment) into one.

        :param batches: The batches to pool.
        :return: The pooled batch.
        """
        return Transitions(
            np.concatenate([b.states for b in batches]),
            np.concatenate([b.actions for b in batches]),
            np.concatenate([b.next_states for b in batches]),
        )


@dataclass(frozen=True)
class LinearMDP:
    """
    Factored MDP with integer state variables, each driven by its own previous value and the action:

    ``x^i_{t+1} = clip(x^i_t + a_t + eps^i_t, low, high)``, with ``eps^i_t`` i.i.d. discrete noise.

    The true parents of ``x^i_{t+1}`` are therefore ``{x^i_t, a_t}``. The paper only says "linear",
    "integer values in [-10, 10]" and "a single action"; the additive form, the action set
    and the noise law below are our choices.

    :param n_vars: Number of state variables (the paper: 3).
    :param low: Smallest value of a state variable (the paper: -10).
    :param high: Largest value of a state variable (the paper: 10).
    :param actions: The action values.
    :param noise_values: Support of the per-variable noise.
    :param noise_probs: Probabilities of ``noise_values`` (0.2/0.6/0.2 makes the transition of
        Figure 3 have probability 0.2 * 0.6 * 0.2 = 0.024, the paper's "about 0.02").
    :param horizon: Episode length (the paper: 10 steps).
    """

    n_vars: int = 3
    low: int = -10
    high: int = 10
    actions: tuple[int, ...] = (-1, 0, 1)
    noise_values: tuple[int, ...] = (-1, 0, 1)
    noise_probs: tuple[float, ...] = (0.2, 0.6, 0.2)
    horizon: int = 10

    def __post_init__(self) -> None:
        if len(self.noise_values) != len(self.noise_probs) or not np.isclose(sum(self.noise_probs), 1.0):
            raise ValueError("noise_probs must be a probability vector matching noise_values")

    @property
    def n_values(self) -> int:
        """Number of values a state variable can take."""
        return self.high - self.low + 1

    @property
    def n_actions(self) -> int:
        """Number of actions."""
        return len(self.actions)

    @property
    def state_shape(self) -> tuple[int, ...]:
        """Shape of a table indexed by states, ``(n_values,) * n_vars``."""
        return (self.n_values,) * self.n_vars

    @property
    def action_column(self) -> int:
        """Column of the action in ``[x_t, a_t]`` (the candidate parents given to ICP)."""
        return self.n_vars

    def true_parents(self) -> list[set[int]]:
        """
        The causal parents of each next-state variable, as columns of ``[x_t, a_t]``.

        :return: ``[{i, n_vars} for each variable i]``.
        """
        return [{i, self.action_column} for i in range(self.n_vars)]

    def action_index(self, actions: np.ndarray) -> np.ndarray:
        """
        Map action values to indices ``0 .. n_actions - 1``.

        :param actions: Action values.
        :return: Action indices.
        """
        return np.searchsorted(np.asarray(self.actions), actions)

    def variable_kernel(self) -> np.ndarray:
        """
        The mechanism shared by every state variable.

        :return: Array ``K`` of shape ``(n_actions, n_values, n_values)`` with
            ``K[a, v, w] = P(x^i_{t+1} = low + w | x^i_t = low + v, a_t = actions[a])``.
        """
        kernel = np.zeros((self.n_actions, self.n_values, self.n_values))
        values = np.arange(self.low, self.high + 1)
        for a_idx, action in enumerate(self.actions):
            for noise, prob in zip(self.noise_values, self.noise_probs):
                nxt = np.clip(values + action + noise, self.low, self.high) - self.low
                np.add.at(kernel[a_idx], (np.arange(self.n_values), nxt), prob)
        return kernel

    def transition_prob(self, state: Sequence[int], action: int, next_state: Sequence[int]) -> float:
        """
        True probability ``P(x_{t+1} = next_state | x_t = state, a_t = action)``.

        :param state: Current state values.
        :param action: Action value.
        :param next_state: Next state values.
        :return: The probability (a product over the state variables).
        """
        kernel = self.variable_kernel()[self.actions.index(action)]
        return float(np.prod([kernel[x - self.low, y - self.low] for x, y in zip(state, next_state)]))

    def step(self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """
        Sample next states for a batch of states and actions.

        :param states: Shape ``(n, n_vars)``.
        :param actions: Action values, shape ``(n,)``.
        :param rng: Random generator.
        :return: Next states, shape ``(n, n_vars)``.
        """
        noise = rng.choice(np.asarray(self.noise_values), size=states.shape, p=np.asarray(self.noise_probs))
        return np.clip(states + actions[:, None] + noise, self.low, self.high)


@dataclass(frozen=True)
class InterventionPolicy:
    """
    A data-collecting policy that softly intervenes on one state variable (one ICP environment).

    The intervention acts only on the inputs ``(x_t, a_t)`` of the mechanisms, never on a mechanism
    itself, so ``P(x^i_{t+1} | x^i_t, a_t)`` is the same in every environment, as ICP requires.
    (The paper speaks of "interventions on the noise variables"; taken literally that changes the
    intervened variable's mechanism and breaks invariance, so we shift its inputs instead.)

    - Initial state: every variable uniform on ``[-init_width, init_width]``, the intervened one
      shifted by ``init_shift``: this shifts the distribution of that variable only.
    - Actions: i.i.d. from ``action_probs``, regardless of the state. ICP can only detect a parent
      whose distribution changes across environments, so the policies differ in how often they
      act (the action is the one input shared by all variables, so this spreads all of them).

    :param intervened: Index of the state variable whose distribution is shifted.
    :param action_probs: Probabilities of the MDP's actions.
    :param init_shift: Shift of the intervened variable's initial distribution.
    :param init_width: Half-width of the initial-state distribution.
    """

    intervened: int
    action_probs: tuple[float, ...] = (0.2, 0.6, 0.2)
    init_shift: int = 2
    init_width: int = 1

    def initial_states(self, mdp: LinearMDP, n: int, rng: np.random.Generator) -> np.ndarray:
        """
        Sample initial states.

        :param mdp: The MDP.
        :param n: Number of episodes.
        :param rng: Random generator.
        :return: Shape ``(n, n_vars)``.
        """
        states = rng.integers(-self.init_width, self.init_width + 1, size=(n, mdp.n_vars))
        states[:, self.intervened] += self.init_shift
        return np.clip(states, mdp.low, mdp.high)

    def initial_distribution(self, mdp: LinearMDP) -> np.ndarray:
        """
        The law of :meth:`initial_states` as a table.

        :param mdp: The MDP.
        :return: Probability table of shape ``mdp.state_shape``.
        """
        offsets = np.arange(-self.init_width, self.init_width + 1)
        table = np.ones(())
        for i in range(mdp.n_vars):
            values = np.clip(offsets + (self.init_shift if i == self.intervened else 0), mdp.low, mdp.high)
            marginal = np.bincount(values - mdp.low, minlength=mdp.n_values) / len(offsets)
            table = table[..., None] * marginal
        return table

    def act(self, mdp: LinearMDP, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """
        Sample actions for a batch of states.

        :param mdp: The MDP.
        :param states: Shape ``(n, n_vars)``.
        :param rng: Random generator.
        :return: Action values, shape ``(n,)``.
        """
        return rng.choice(np.asarray(mdp.actions), size=len(states), p=np.asarray(self.action_probs))

    def collect(self, mdp: LinearMDP, n_samples: int, rng: np.random.Generator) -> Transitions:
        """
        Roll out ``ceil(n_samples / horizon)`` episodes and keep the first ``n_samples`` transitions.

        :param mdp: The MDP.
        :param n_samples: Number of transitions.
        :param rng: Random generator.
        :return: The transitions, episode after episode.
        """
        n_episodes = -(-n_samples // mdp.horizon)
        states = np.empty((n_episodes, mdp.horizon, mdp.n_vars), dtype=np.int64)
        actions = np.empty((n_episodes, mdp.horizon), dtype=np.int64)
        next_states = np.empty_like(states)
        current = self.initial_states(mdp, n_episodes, rng)
        for t in range(mdp.horizon):
            states[:, t] = current
            actions[:, t] = self.act(mdp, current, rng)
            current = mdp.step(current, actions[:, t], rng)
            next_states[:, t] = current
        flat = Transitions(states.reshape(-1, mdp.n_vars), actions.reshape(-1), next_states.reshape(-1, mdp.n_vars))
        return flat.head(n_samples)


#: Action probabilities of the three default policies: same mean, different spread, so that the
#: action's distribution changes across environments and ICP can detect it as a parent.
DEFAULT_ACTION_PROBS = ((0.2, 0.6, 0.2), (0.05, 0.9, 0.05), (0.35, 0.3, 0.35))


def make_environments(
    mdp: LinearMDP,
    action_probs: Sequence[tuple[float, ...]] | None = None,
    init_shift: int = 2,
    init_width: int = 1,
) -> list[InterventionPolicy]:
    """
    One data-collecting policy per state variable, policy ``k`` intervening on variable ``k``.

    :param mdp: The MDP.
    :param action_probs: Action probabilities of each policy (default: :data:`DEFAULT_ACTION_PROBS`,
        cycled if there are more variables than entries).
    :param init_shift: Shift of the intervened variable's initial distribution.
    :param init_width: Half-width of the initial-state distribution.
    :return: ``n_vars`` policies.
    """
    probs = DEFAULT_ACTION_PROBS if action_probs is None else tuple(action_probs)
    return [
        InterventionPolicy(k, tuple(probs[k % len(probs)]), init_shift=init_shift, init_width=init_width)
        for k in range(mdp.n_vars)
    ]


def collect_environments(
    mdp: LinearMDP, policies: Sequence[InterventionPolicy], n_samples: int, rng: np.random.Generator
) -> list[Transitions]:
    """
    Collect ``n_samples`` transitions with each policy.

    :param mdp: The MDP.
    :param policies: One policy per environment.
    :param n_samples: Transitions per environment.
    :param rng: Random generator (consumed in policy order).
    :return: One batch per environment.
    """
    return [policy.collect(mdp, n_samples, rng) for policy in policies]
