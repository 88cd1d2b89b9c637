"""
Nested hyperparameters for rl-zoo3: ``model_trainer_kwargs`` and ``dynamics_kwargs`` overrides are merged
into the yml entry's dicts instead of replacing them.

rl-zoo3 applies every override with ``dict.update``: ``-params 'model_trainer_kwargs:dict(invariance_weight=0.5)'``,
an ``-optimize`` trial and a stored trial (``--trial-id``) would each drop the yml's other trainer options
(e.g. ``critic_hidden``). :func:`merging_nested_hyperparameters` patches rl-zoo3's ``ExperimentManager``
while ``python -m sb3_invariant_mbrl.zoo train`` runs, so that the precedence stays rl-zoo3's
(yml < stored trial < ``-params``; yml and ``-params`` < ``-optimize``'s sample) but these dicts are merged
key by key. It also makes ``--trial-id 0`` work: rl-zoo3 tests the id for truth and ignores trial 0.
"""

import io
import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, redirect_stdout
from typing import Any

#: Hyperparameters whose dict values are merged with the yml's rather than replacing them.
NESTED_KEYS = ("model_trainer_kwargs", "dynamics_kwargs")


def _deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in override.items():
        both_dicts = isinstance(merged.get(key), Mapping) and isinstance(value, Mapping)
        merged[key] = _deep_merge(merged[key], value) if both_dicts else value
    return merged


def merge_nested(base: Mapping[str, Any], override: Mapping[str, Any], keys: tuple[str, ...] = NESTED_KEYS) -> dict[str, Any]:
    """
    ``override``, with each of its ``keys`` whose value is a dict merged (recursively) into ``base``'s dict.

    A non-dict value on either side replaces as ``dict.update`` would; keys of ``base`` that ``override``
    lacks are not added, so the result is still an override to apply with ``update``.
    """
    merged = dict(override)
    for key in keys:
        if isinstance(base.get(key), Mapping) and isinstance(override.get(key), Mapping):
            merged[key] = _deep_merge(base[key], override[key])
    return merged


def _load_trial(manager: Any) -> dict[str, Any]:
    """The converted hyperparameters of ``--trial-id`` (0 included), or ``{}`` when no trial is asked for."""
    if manager.trial_id is None or not (manager.storage and manager.study_name):
        return {}
    print(f"Loading trial {manager.trial_id} of the Optuna study {manager.study_name!r}...")
    try:
        return manager.load_trial(manager.storage, manager.study_name, manager.trial_id)
    except IndexError:
        raise SystemExit(
            f"error: --trial-id {manager.trial_id}: the study {manager.study_name!r} has no such trial."
        ) from None


def _read_merged(manager: Any, read: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """rl-zoo3's ``read_hyperparameters`` with the trial and ``-params`` overrides merged as described above."""
    custom, trial_id = manager.custom_hyperparams, manager.trial_id
    trial = _load_trial(manager)
    if not trial and not custom:
        return read(manager)
    manager.custom_hyperparams, manager.trial_id = None, None
    try:
        with redirect_stdout(io.StringIO()):  # the yml entry alone, read the way rl-zoo3 reads it
            entry, _ = read(manager)
        with_trial = {**entry, **merge_nested(entry, trial)}
        manager.custom_hyperparams = {**merge_nested(entry, trial), **merge_nested(with_trial, custom or {})}
        return read(manager)  # prints the hyperparameters actually used
    finally:
        manager.custom_hyperparams, manager.trial_id = custom, trial_id


_objective_base = threading.local()  # the ExperimentManager's hyperparameters, per optuna worker thread


def _merging_sampler(sampler: Any) -> Any:
    def sample(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
        return merge_nested(getattr(_objective_base, "hyperparams", {}), sampler(trial, n_actions, n_envs, additional_args))

    return sample


@contextmanager
def merging_nested_hyperparameters(algorithms: tuple[str, ...]) -> Iterator[None]:
    """
    Within the block, rl-zoo3 merges :data:`NESTED_KEYS` overrides (see the module docstring) for every
    algorithm, and the ``-optimize`` samples of ``algorithms`` (already registered) with the yml entry.
    """
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.exp_manager import ExperimentManager

    read, objective = ExperimentManager.read_hyperparameters, ExperimentManager.objective
    samplers = {
        name: hyperparams_opt.HYPERPARAMS_SAMPLER[name] for name in algorithms if name in hyperparams_opt.HYPERPARAMS_SAMPLER
    }

    def read_hyperparameters(self: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        return _read_merged(self, read)

    def merging_objective(self: Any, trial: Any) -> float:
        _objective_base.hyperparams = self._hyperparams
        try:
            return objective(self, trial)
        finally:
            del _objective_base.hyperparams

    ExperimentManager.read_hyperparameters, ExperimentManager.objective = read_hyperparameters, merging_objective
    hyperparams_opt.HYPERPARAMS_SAMPLER.update({name: _merging_sampler(sampler) for name, sampler in samplers.items()})
    try:
        yield
    finally:
        ExperimentManager.read_hyperparameters, ExperimentManager.objective = read, objective
        hyperparams_opt.HYPERPARAMS_SAMPLER.update(samplers)
