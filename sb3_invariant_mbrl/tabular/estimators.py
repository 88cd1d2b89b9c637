"""Transition-model estimators: the MLE of Eq. 2 and the invariant (per-variable) estimator of Eq. 3."""

import string
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from scipy import sparse

from sb3_invariant_mbrl.tabular.mdp import LinearMDP, Transitions

#: How a (state, action) pair, or a parent configuration, that the data never shows is predicted.
#: "stay": the variable keeps its value (our default; the paper does not say). A factor whose parents
#: leave out x^i cannot see x^i's value, so there "stay" predicts uniform: the point estimate of Eq. 3
#: (:func:`invariant_estimates`) and the tables of :class:`ProductModel` follow this one rule.
#: "uniform": every value is equally likely.
UNSEEN_RULES = ("stay", "uniform")


def _check_unseen(unseen: str) -> None:
    if unseen not in UNSEEN_RULES:
        raise ValueError(f"unseen must be one of {UNSEEN_RULES}, not {unseen!r}")


def _inputs(transitions: Transitions) -> np.ndarray:
    # The candidate parents [x_t, a_t] as one integer matrix, in the column convention of ICP.
    return np.column_stack([transitions.states, transitions.actions])


def _prefix_frequencies(match: np.ndarray, hit: np.ndarray, sizes: Sequence[int], fallback: float) -> np.ndarray:
    # Empirical frequency of `hit` among the `match` rows of the first n rows, for each n in sizes.
    idx = np.asarray(sizes, dtype=np.int64) - 1
    n_match = np.cumsum(match)[idx]
    n_hit = np.cumsum(hit & match)[idx]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n_match > 0, n_hit / np.maximum(n_match, 1), fallback)


def _default_sizes(transitions: Transitions, sizes: Sequence[int] | None) -> Sequence[int]:
    sizes = [len(transitions)] if sizes is None else sizes
    if min(sizes) < 1 or max(sizes) > len(transitions):
        raise ValueError(f"sizes must lie in [1, {len(transitions)}]")
    return sizes


class TransitionQuery(NamedTuple):
    """
    One transition ``(x_t, a_t, x_{t+1})`` whose probability is estimated.

    :param state: Current state values ``x_t``.
    :param action: Action value ``a_t``.
    :param next_state: Next state values ``x_{t+1}``.
    """

    state: tuple[int, ...]
    action: int
    next_state: tuple[int, ...]


def mle_estimates(
    mdp: LinearMDP,
    transitions: Transitions,
    query: TransitionQuery,
    sizes: Sequence[int] | None = None,
    unseen: str = "stay",
) -> np.ndarray:
    """
    Eq. 2: the frequency of ``query.next_state`` among the samples whose ``(x_t, a_t)`` equals
    ``(query.state, query.action)`` exactly.

    :param mdp: The MDP (for the value range).
    :param transitions: The data, in collection order.
    :param query: The transition to estimate.
    :param sizes: Evaluate on the first ``n`` samples for each ``n`` (default: all samples).
    :param unseen: Prediction when the query's ``(x_t, a_t)`` is absent, see :data:`UNSEEN_RULES`.
    :return: One estimate per size.
    """
    _check_unseen(unseen)
    sizes = _default_sizes(transitions, sizes)
    match = (_inputs(transitions) == np.append(query.state, query.action)).all(axis=1)
    hit = (transitions.next_states == np.asarray(query.next_state)).all(axis=1)
    stays = float(np.array_equal(query.state, query.next_state))
    fallback = stays if unseen == "stay" else 1.0 / mdp.n_values**mdp.n_vars
    return _prefix_frequencies(match, hit, sizes, fallback)


def invariant_estimates(
    mdp: LinearMDP,
    transitions: Transitions,
    query: TransitionQuery,
    parents: Sequence[set[int]],
    sizes: Sequence[int] | None = None,
    unseen: str = "stay",
) -> np.ndarray:
    """
    Eq. 3: ``prod_i P(x^i_{t+1} | PA(x^i_{t+1}))``, each factor being the frequency of
    ``query.next_state[i]`` among *all* samples whose parents take the values they have in the
    query: every full state in the same abstract state is pooled.

    :param mdp: The MDP (for the value range).
    :param transitions: The data, in collection order.
    :param query: The transition to estimate.
    :param parents: Parent columns of each next-state variable (columns of ``[x_t, a_t]``).
    :param sizes: As in :func:`mle_estimates`.
    :param unseen: As in :func:`mle_estimates`, for a parent configuration absent from the data; "stay" gives
        a uniform factor where the parents leave out the variable itself (see :data:`UNSEEN_RULES`).
    :return: One estimate per size.
    """
    _check_unseen(unseen)
    sizes = _default_sizes(transitions, sizes)
    inputs, values = _inputs(transitions), np.append(query.state, query.action)
    estimate = np.ones(len(sizes))
    for i, parent_set in enumerate(parents):
        cols = sorted(parent_set)
        match = (inputs[:, cols] == values[cols]).all(axis=1)
        hit = transitions.next_states[:, i] == query.next_state[i]
        stays = unseen == "stay" and i in parent_set  # the rule of UNSEEN_RULES, as in ProductModel
        fallback = float(query.state[i] == query.next_state[i]) if stays else 1.0 / mdp.n_values
        estimate *= _prefix_frequencies(match, hit, sizes, fallback)
    return estimate


def resolve_parents(mdp: LinearMDP, estimates: Sequence[set[int] | None]) -> list[set[int]]:
    """
    Turn ICP estimates into parent sets usable by :class:`ProductModel`.

    ICP returns ``None`` when it rejects every set (a model violation); we then condition that
    variable on all of ``(x_t, a_t)``, which is the MLE's choice (the paper does not say).

    :param mdp: The MDP.
    :param estimates: One ICP estimate per state variable.
    :return: One parent set per state variable.
    """
    everything = set(range(mdp.n_vars + 1))
    return [everything if est is None else set(est) for est in estimates]


def _table_shape(mdp: LinearMDP, cols: Sequence[int]) -> tuple:
    # A factor's table: one axis per parent column (the action has n_actions values), then x'^i.
    return tuple(mdp.n_actions if c == mdp.n_vars else mdp.n_values for c in cols) + (mdp.n_values,)


def _unseen_table(mdp: LinearMDP, i: int, cols: Sequence[int], unseen: str) -> np.ndarray:
    # The factor's prediction for parent configurations absent from the data.
    shape = _table_shape(mdp, cols)
    if unseen == "uniform" or i not in cols:
        # Without x^i among the parents "stay" is undefined: uniform instead (see UNSEEN_RULES).
        return np.full(shape, 1.0 / mdp.n_values)
    view = [1] * len(shape)
    view[list(cols).index(i)] = view[-1] = mdp.n_values
    return np.broadcast_to(np.eye(mdp.n_values).reshape(view), shape)


class TabularModel(ABC):
    """
    A transition model of a :class:`LinearMDP`, queried point-wise or through expectations.

    :param mdp: The MDP (value range, actions).
    """

    def __init__(self, mdp: LinearMDP) -> None:
        self.mdp = mdp

    @abstractmethod
    def prob(self, state: Sequence[int], action: int, next_state: Sequence[int]) -> float:
        """
        ``P(x_{t+1} = next_state | x_t = state, a_t = action)`` under the model.

        :param state: Current state values.
        :param action: Action value.
        :param next_state: Next state values.
        :return: The probability.
        """

    @abstractmethod
    def expected_next_value(self, values: np.ndarray) -> np.ndarray:
        """
        ``E[V(x_{t+1}) | x_t, a_t]`` for every state and action.

        :param values: ``V``, shape ``mdp.state_shape``.
        :return: Shape ``(n_actions, *mdp.state_shape)``.
        """


class ProductModel(TabularModel):
    """
    A factored transition model ``P(x' | x, a) = prod_i P_i(x'^i | parents_i)``.

    Factor ``i`` is stored as a table of shape ``(*cardinalities of its parents, n_values)``,
    parents in increasing column order (columns of ``[x_t, a_t]``; column ``n_vars`` is the
    action). The ``n_states x n_states`` matrix is never built: expectations are contracted
    factor by factor.

    :param mdp: The MDP (value range, actions).
    :param parents: Parent columns of each next-state variable.
    :param tables: Conditional probability table of each next-state variable.
    """

    def __init__(self, mdp: LinearMDP, parents: Sequence[set[int]], tables: Sequence[np.ndarray]) -> None:
        super().__init__(mdp)
        self.parents = [sorted(p) for p in parents]
        self.tables = [np.asarray(t, dtype=float) for t in tables]
        for cols, table in zip(self.parents, self.tables):
            if table.shape != _table_shape(mdp, cols):
                raise ValueError(f"table of shape {table.shape} does not match parents {cols}")

    @classmethod
    def from_mdp(cls, mdp: LinearMDP) -> "ProductModel":
        """
        The true model of the MDP.

        :param mdp: The MDP.
        :return: Factors ``P(x'^i | x^i, a)`` from :meth:`LinearMDP.variable_kernel`.
        """
        table = mdp.variable_kernel().transpose(1, 0, 2)  # (x^i, a, x'^i)
        return cls(mdp, mdp.true_parents(), [table] * mdp.n_vars)

    @classmethod
    def from_transitions(
        cls, mdp: LinearMDP, transitions: Transitions, parents: Sequence[set[int]], unseen: str = "stay"
    ) -> "ProductModel":
        """
        Eq. 3 for every parent configuration at once (the invariant estimator).

        :param mdp: The MDP.
        :param transitions: The data (e.g. pooled over environments).
        :param parents: Parent columns of each next-state variable.
        :param unseen: Prediction for parent configurations absent from the data.
        :return: The estimated model.
        """
        _check_unseen(unseen)
        inputs = _inputs(transitions) - np.append(np.full(mdp.n_vars, mdp.low), 0)
        inputs[:, mdp.n_vars] = mdp.action_index(transitions.actions)
        nxt = transitions.next_states - mdp.low
        tables = []
        for i, cols in enumerate(sorted(p) for p in parents):
            shape = _table_shape(mdp, cols)
            flat = np.ravel_multi_index(tuple(inputs[:, c] for c in cols) + (nxt[:, i],), shape)
            counts = np.bincount(flat, minlength=int(np.prod(shape))).reshape(shape).astype(float)
            totals = counts.sum(axis=-1, keepdims=True)
            fallback = _unseen_table(mdp, i, cols, unseen)
            tables.append(np.where(totals > 0, counts / np.maximum(totals, 1), fallback))
        return cls(mdp, parents, tables)

    def prob(self, state: Sequence[int], action: int, next_state: Sequence[int]) -> float:
        index = [x - self.mdp.low for x in state] + [self.mdp.actions.index(action)]
        return float(
            np.prod(
                [
                    table[tuple(index[c] for c in cols) + (next_state[i] - self.mdp.low,)]
                    for i, (cols, table) in enumerate(zip(self.parents, self.tables))
                ]
            )
        )

    def expected_next_value(self, values: np.ndarray) -> np.ndarray:
        d = self.mdp.n_vars
        current, upcoming = string.ascii_lowercase[:d] + "z", string.ascii_uppercase[:d]
        operands = [f"{''.join(current[c] for c in cols)}{upcoming[i]}" for i, cols in enumerate(self.parents)]
        used = set("".join(operands))
        out = "".join(ch for ch in "z" + current[:d] if ch in used)
        result = np.einsum(f"{','.join(operands)},{upcoming}->{out}", *self.tables, values, optimize=True)
        # Variables that no factor depends on do not change the expectation: broadcast over them.
        full = "z" + current[:d]
        result = result.reshape([result.shape[out.index(ch)] if ch in out else 1 for ch in full])
        return np.broadcast_to(result, (self.mdp.n_actions,) + self.mdp.state_shape)


class MLEModel(TabularModel):
    """
    The MLE of Eq. 2 for every ``(state, action)`` pair: one sparse ``n_states x n_states`` matrix
    per action, rows normalised by the visit counts.

    :param mdp: The MDP.
    :param transitions: The data.
    :param unseen: Prediction for ``(state, action)`` pairs absent from the data.
    """

    def __init__(self, mdp: LinearMDP, transitions: Transitions, unseen: str = "stay") -> None:
        _check_unseen(unseen)
        super().__init__(mdp)
        self.unseen = unseen
        n_states = mdp.n_values**mdp.n_vars
        src = self.state_index(transitions.states)
        dst = self.state_index(transitions.next_states)
        act = mdp.action_index(transitions.actions)
        self.matrices, self.seen = [], np.zeros((mdp.n_actions, n_states), dtype=bool)
        for a in range(mdp.n_actions):
            mask = act == a
            counts = sparse.coo_matrix((np.ones(mask.sum()), (src[mask], dst[mask])), shape=(n_states, n_states)).tocsr()
            visits = np.asarray(counts.sum(axis=1)).ravel()
            self.seen[a] = visits > 0
            self.matrices.append(sparse.diags(1.0 / np.maximum(visits, 1)) @ counts)

    def state_index(self, states: np.ndarray) -> np.ndarray:
        """
        Flat index of each state in a table of shape ``mdp.state_shape``.

        :param states: Shape ``(n, n_vars)``.
        :return: Shape ``(n,)``.
        """
        return np.ravel_multi_index(tuple((np.asarray(states) - self.mdp.low).T), self.mdp.state_shape)

    def prob(self, state: Sequence[int], action: int, next_state: Sequence[int]) -> float:
        a = self.mdp.actions.index(action)
        src, dst = self.state_index([state])[0], self.state_index([next_state])[0]
        if self.seen[a, src]:
            return float(self.matrices[a][src, dst])
        if self.unseen == "stay":
            return float(src == dst)
        return 1.0 / self.mdp.n_values**self.mdp.n_vars

    def expected_next_value(self, values: np.ndarray) -> np.ndarray:
        flat = values.ravel()
        fallback = flat if self.unseen == "stay" else np.full_like(flat, flat.mean())
        out = np.stack([np.where(seen, m @ flat, fallback) for m, seen in zip(self.matrices, self.seen)])
        return out.reshape((self.mdp.n_actions,) + self.mdp.state_shape)
