"""Planning on a (true or estimated) tabular model: value iteration and Algorithm 1 of the paper."""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sb3_invariant_mbrl.tabular.estimators import ProductModel, TabularModel, resolve_parents
from sb3_invariant_mbrl.tabular.icp import MDP_ALPHA, ICPResult, find_parents
from sb3_invariant_mbrl.tabular.mdp import InterventionPolicy, LinearMDP, Transitions


def goal_reward(mdp: LinearMDP, goal: Sequence[int] = (3, 3, 3), radius: int = 1) -> np.ndarray:
    """
    Reward 1 in every state within ``radius`` (max-norm) of ``goal``, 0 elsewhere.

    The paper leaves the reward of Algorithm 1 open ("a given reward function"); a goal region
    away from where the data-collecting policies spend their time rewards generalisation.

    :param mdp: The MDP.
    :param goal: Centre of the goal region.
    :param radius: Half-width of the goal region.
    :return: Reward table of shape ``mdp.state_shape``.
    """
    grids = np.meshgrid(*[np.arange(mdp.low, mdp.high + 1)] * mdp.n_vars, indexing="ij")
    distance = np.max([np.abs(g - c) for g, c in zip(grids, goal)], axis=0)
    return (distance <= radius).astype(float)


def _bellman_iterate(
    model: TabularModel,
    reward: np.ndarray,
    gamma: float,
    policy: np.ndarray | None,
    tol: float,
    max_iter: int,
) -> tuple[np.ndarray, np.ndarray]:
    # Iterate V <- max_a (or a = policy) [r + gamma E V']; return (V, Q) at convergence.
    # A sweep changing V by less than tol (1 - gamma) / gamma leaves V within tol of the fixed point.
    threshold = tol * (1 - gamma) / gamma
    values = np.zeros_like(reward)
    for _ in range(max_iter):
        q_values = reward[None] + gamma * model.expected_next_value(values)
        if policy is None:
            new_values = q_values.max(axis=0)
        else:
            new_values = np.take_along_axis(q_values, policy[None], axis=0)[0]
        converged = np.max(np.abs(new_values - values)) < threshold
        values = new_values
        if converged:
            break
    return values, q_values


def value_iteration(
    model: TabularModel, reward: np.ndarray, gamma: float = 0.9, tol: float = 1e-6, max_iter: int = 1000
) -> tuple[np.ndarray, np.ndarray]:
    """
    Optimal values and a greedy policy of a model (``V = max_a r + gamma E[V(x')]``, reward on
    the current state).

    :param model: The transition model.
    :param reward: Reward table of shape ``state_shape``.
    :param gamma: Discount factor.
    :param tol: Accuracy: stop once the values are within ``tol`` of the fixed point (max-norm).
    :param max_iter: Maximum number of sweeps.
    :return: The values and the greedy policy (action indices; ties go to the first action).
    """
    values, q_values = _bellman_iterate(model, reward, gamma, None, tol, max_iter)
    return values, q_values.argmax(axis=0)


def evaluate_policy(
    model: TabularModel,
    reward: np.ndarray,
    policy: np.ndarray,
    gamma: float = 0.9,
    tol: float = 1e-6,
    max_iter: int = 1000,
) -> np.ndarray:
    """
    Values of a deterministic policy under a model.

    :param model: The transition model (the true one, to measure a planned policy).
    :param reward: Reward table of shape ``state_shape``.
    :param policy: Action index for every state, shape ``state_shape``.
    :param gamma: Discount factor.
    :param tol: Accuracy: stop once the values are within ``tol`` of the fixed point (max-norm).
    :param max_iter: Maximum number of sweeps.
    :return: The values, shape ``state_shape``.
    """
    return _bellman_iterate(model, reward, gamma, policy, tol, max_iter)[0]


def initial_state_distribution(mdp: LinearMDP, policies: Sequence[InterventionPolicy]) -> np.ndarray:
    """
    The initial-state distribution of the data-collecting policies, mixed with equal weights.

    :param mdp: The MDP.
    :param policies: The data-collecting policies (one per environment).
    :return: Probability table of shape ``mdp.state_shape``.
    """
    weights = np.zeros(mdp.state_shape)
    for policy in policies:
        weights += policy.initial_distribution(mdp)
    return weights / len(policies)


def value_gap(
    true_model: TabularModel,
    reward: np.ndarray,
    policy: np.ndarray,
    optimal_values: np.ndarray,
    gamma: float = 0.9,
    weights: np.ndarray | None = None,
) -> float:
    """
    ``E_x[V*(x) - V^policy(x)]`` under the true model.

    :param true_model: The true model.
    :param reward: Reward table.
    :param policy: The policy to measure (e.g. planned on an estimated model).
    :param optimal_values: ``V*`` of the true model (from :func:`value_iteration`).
    :param gamma: Discount factor.
    :param weights: Distribution of ``x`` over states (e.g. :func:`initial_state_distribution`);
        ``None`` for uniform over all states.
    :return: The expected value gap (0 for an optimal policy).
    """
    gap = optimal_values - evaluate_policy(true_model, reward, policy, gamma)
    return float(np.mean(gap) if weights is None else np.sum(weights * gap))


@dataclass
class InvariantPlan:
    """
    Output of :func:`linear_model_invariant_mbrl`.

    :param icp: ICP result of each state variable.
    :param parents: Parent sets used by the model.
    :param model: The estimated product model.
    :param values: Optimal values of the estimated model.
    :param policy: Its greedy policy.
    """

    icp: list[ICPResult]
    parents: list[set[int]]
    model: ProductModel
    values: np.ndarray
    policy: np.ndarray


def linear_model_invariant_mbrl(
    mdp: LinearMDP,
    batches: Sequence[Transitions],
    reward: np.ndarray,
    alpha: float = MDP_ALPHA,
    gamma: float = 0.9,
    unseen: str = "stay",
    icp_samples: int | None = None,
    parents: Sequence[set[int]] | None = None,
) -> InvariantPlan:
    """
    Algorithm 1 (Linear Model-Invariant MBRL): ICP for the parents of each state variable, the
    invariant estimate (Eq. 3) of each factor from the pooled buffer, then planning on the product.

    :param mdp: The MDP.
    :param batches: The replay buffer, one batch per environment (data-collecting policy).
    :param reward: Reward table of shape ``mdp.state_shape``.
    :param alpha: Level of ICP's tests.
    :param gamma: Discount factor.
    :param unseen: Prediction for parent configurations absent from the data.
    :param icp_samples: Run ICP on the first ``icp_samples`` transitions of each batch only
        (``None``: all of them). The model is always estimated from everything.
    :param parents: Skip ICP and use these parent sets (e.g. ``mdp.true_parents()``).
    :return: The ICP results (empty if ``parents`` was given), the model and the planned policy.
    """
    icp: list[ICPResult] = []
    if parents is None:
        icp = find_parents([b.head(len(b) if icp_samples is None else icp_samples) for b in batches], alpha)
        parents = resolve_parents(mdp, [r.estimate for r in icp])
    model = ProductModel.from_transitions(mdp, Transitions.concatenate(batches), parents, unseen=unseen)
    values, policy = value_iteration(model, reward, gamma)
    return InvariantPlan(icp, list(parents), model, values, policy)
