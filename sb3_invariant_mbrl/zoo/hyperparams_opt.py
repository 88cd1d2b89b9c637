"""
Optuna search spaces of ``sac_svg`` and ``invariant_sac_svg`` for rl-zoo3's ``-optimize``; ``tqc_svg`` and
``invariant_tqc_svg`` search the same spaces (the quantile settings stay as the yml sets them).

rl-zoo3 calls a sampler as ``sampler(trial, n_actions, n_envs, additional_args)`` and updates the yml's
hyperparameters with the returned constructor arguments; a converter maps a stored trial's raw
``trial.params`` back to those arguments (``--storage ... --study-name ... --trial-id N``). Here each
sampler only suggests the raw parameters and hands them to its converter, so both paths agree.

What is searched: the SAC-SVG-specific knobs (horizon, model learning rate, model batch size, model
updates per step, the value expansion's trust rule) and the SAC ones that interact with them (learning rate,
batch size, tau, gamma). Network sizes, the entropy schedule and the warm-up lengths stay as the yml sets them.
A trust rule is tried with its default options: the sample sets ``expansion_trust_kwargs={}``, replacing the yml's.
"""

from typing import Any

import optuna

#: Horizons tried: the paper's H-3 / H-4 / H-5 and the shortest expansion, H-2.
HORIZONS = (2, 3, 4, 5)
#: ``expansion_trust`` values tried, by their stored name: no rule (``"none"``, stored as a string so every
#: optuna storage keeps it) and every rule of :data:`~sb3_invariant_mbrl.algorithms.expansion_trust.EXPANSION_TRUST`,
#: the research shelf's included, in the order the search space always had: optuna refuses to resume a study whose
#: categorical choices changed.
TRUST_RULES = ("none", "disagreement", "in_range", "error")


def convert_sac_svg_params(params: dict[str, Any]) -> dict[str, Any]:
    """
    Raw optuna parameters of :func:`sample_sac_svg_params` -> ``SACSVG`` constructor arguments. A trial stored before
    ``expansion_trust`` was searched has no such parameter, and keeps the yml's rule.
    """
    converted = {
        "horizon": int(params["horizon"]),
        "learning_rate": float(params["learning_rate"]),
        "model_learning_rate": float(params["model_learning_rate"]),
        "batch_size": 2 ** int(params["batch_size_pow"]),
        "model_batch_size": 2 ** int(params["model_batch_size_pow"]),
        "model_gradient_steps": int(params["model_gradient_steps"]),
        "tau": float(params["tau"]),
        "gamma": 1.0 - float(params["one_minus_gamma"]),
    }
    if "expansion_trust" in params:
        rule = params["expansion_trust"]
        converted.update(expansion_trust=None if rule == "none" else rule, expansion_trust_kwargs={})
    return converted


def convert_invariant_sac_svg_params(params: dict[str, Any]) -> dict[str, Any]:
    """
    As :func:`convert_sac_svg_params`, plus the invariance weight, passed as
    ``model_trainer_kwargs=dict(invariance_weight=...)``.
    ``python -m sb3_invariant_mbrl.zoo train`` merges it into the yml's ``model_trainer_kwargs``
    (:mod:`sb3_invariant_mbrl.zoo.nested`); rl-zoo3 alone would replace that dict.
    """
    return {
        **convert_sac_svg_params(params),
        "model_trainer_kwargs": {"invariance_weight": float(params["invariance_weight"])},
    }


def _suggest_sac_svg(trial: optuna.Trial) -> dict[str, Any]:
    return {
        "horizon": trial.suggest_categorical("horizon", list(HORIZONS)),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 1e-3, log=True),
        "model_learning_rate": trial.suggest_float("model_learning_rate", 1e-4, 3e-3, log=True),
        # SAC batch 64 .. 1024 (reference 1024), model windows 32 .. 512 (reference 512)
        "batch_size_pow": trial.suggest_int("batch_size_pow", 6, 10),
        "model_batch_size_pow": trial.suggest_int("model_batch_size_pow", 5, 9),
        "model_gradient_steps": trial.suggest_int("model_gradient_steps", 1, 4),
        "tau": trial.suggest_float("tau", 1e-3, 2e-2, log=True),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 1e-3, 3e-2, log=True),
        "expansion_trust": trial.suggest_categorical("expansion_trust", list(TRUST_RULES)),
    }


def sample_sac_svg_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """rl-zoo3 sampler of ``sac_svg``."""
    return convert_sac_svg_params(_suggest_sac_svg(trial))


def sample_invariant_sac_svg_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """rl-zoo3 sampler of ``invariant_sac_svg``: the ``sac_svg`` space and the invariance weight (0.1 .. 10)."""
    params = _suggest_sac_svg(trial)
    params["invariance_weight"] = trial.suggest_float("invariance_weight", 0.1, 10.0, log=True)
    return convert_invariant_sac_svg_params(params)


SAMPLERS = {
    "sac_svg": sample_sac_svg_params,
    "invariant_sac_svg": sample_invariant_sac_svg_params,
    "tqc_svg": sample_sac_svg_params,
    "invariant_tqc_svg": sample_invariant_sac_svg_params,
}
CONVERTERS = {
    "sac_svg": convert_sac_svg_params,
    "invariant_sac_svg": convert_invariant_sac_svg_params,
    "tqc_svg": convert_sac_svg_params,
    "invariant_tqc_svg": convert_invariant_sac_svg_params,
}
