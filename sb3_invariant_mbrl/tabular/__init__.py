"""
Tabular proof of concept of model-invariant MBRL (paper Section 5, "Linear Case: Certainty
Equivalence"): a factored linear MDP, ICP for the parents of each next-state variable, the MLE
and invariant transition estimators, and planning on the estimated model (Algorithm 1).

Only numpy, scipy, pandas and matplotlib are needed (no torch, no Stable-Baselines3).
"""

from sb3_invariant_mbrl.tabular.estimators import (
    MLEModel,
    ProductModel,
    TabularModel,
    TransitionQuery,
    invariant_estimates,
    mle_estimates,
    resolve_parents,
)
from sb3_invariant_mbrl.tabular.icp import ICPResult, find_parents, fit_icp
from sb3_invariant_mbrl.tabular.mdp import (
    InterventionPolicy,
    LinearMDP,
    Transitions,
    collect_environments,
    make_environments,
)
from sb3_invariant_mbrl.tabular.planning import (
    evaluate_policy,
    goal_reward,
    linear_model_invariant_mbrl,
    value_gap,
    value_iteration,
)

__all__ = [
    "ICPResult",
    "InterventionPolicy",
    "LinearMDP",
    "MLEModel",
    "ProductModel",
    "TabularModel",
    "TransitionQuery",
    "Transitions",
    "collect_environments",
    "evaluate_policy",
    "find_parents",
    "fit_icp",
    "goal_reward",
    "invariant_estimates",
    "linear_model_invariant_mbrl",
    "make_environments",
    "mle_estimates",
    "resolve_parents",
    "value_gap",
    "value_iteration",
]
