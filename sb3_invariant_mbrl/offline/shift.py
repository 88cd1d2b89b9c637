"""
Model error under a policy shift, and reliance on non-parents.

Fit each trainer on data of one policy and score it on data of another: on the ground-truth testbed
(:mod:`sb3_invariant_mbrl.envs.spurious`), on fresh behaviour-policy episodes (in distribution) and on
shifted-policy episodes; on a saved buffer, on the transitions right after the training slice (in distribution)
and on the last ones (a later policy). On the testbed it also measures how much each predicted variable relies
on inputs that are not its parents: the input Jacobian ``|d f_i / d u_j|`` of the model's one-step prediction,
``u = [x, a]``, averaged over ground-truth non-parents ``j``, relative to the parents.
"""

import dataclasses
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from tqdm import tqdm

from sb3_invariant_mbrl.buffers import chronological_size, gather_windows
from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS, SpuriousCorrelationEnv
from sb3_invariant_mbrl.evaluation import prediction_error
from sb3_invariant_mbrl.offline.evaluate import FitConfig, fit_trainer, held_out_windows, resolve_trainer
from sb3_invariant_mbrl.offline.replay import ReplayBufferError
from sb3_invariant_mbrl.sensitivity import input_sensitivity
from sb3_invariant_mbrl.trainers import ModelTrainer
from sb3_invariant_mbrl.world_model.normalizer import RunningNormalizer

#: Columns of the error CSV: ``test`` is ``"in_distribution"`` or ``"shifted"``.
SHIFT_FIELDS = ("trainer", "seed", "size", "test", "horizon", "error", "raw_error")
#: Columns of the reliance CSV (testbed only).
RELIANCE_FIELDS = ("trainer", "seed", "size", "nonparent_sensitivity", "parent_sensitivity", "reliance")
TESTS = ("in_distribution", "shifted")


def collect_testbed_buffer(env_id: str, policy_name: str, n_transitions: int, seed: int) -> ReplayBuffer:
    """
    Roll the testbed's ``policy_name`` policy for ``n_transitions`` steps (one env, episodes truncated by the
    registered time limit) into an SB3 ``ReplayBuffer``, as SB3 itself would store them.
    """
    if env_id not in TESTBED_ENVS:
        raise ReplayBufferError(
            f"{env_id!r} is not a testbed env: use one of {sorted(TESTBED_ENVS)}, or pass a saved buffer instead."
        )
    env = gym.make(env_id)
    testbed: SpuriousCorrelationEnv = env.unwrapped  # type: ignore[assignment]
    policy, rng = testbed.policy(policy_name), np.random.default_rng(seed)
    buffer = rollout_buffer(env, lambda observation: policy(observation[None], rng)[0], n_transitions, seed)
    env.close()
    return buffer


def rollout_buffer(env: gym.Env, act: Callable[[np.ndarray], np.ndarray], n_transitions: int, seed: int) -> ReplayBuffer:
    """
    Roll ``act(observation) -> action`` in ``env`` (reset with ``seed``) for ``n_transitions`` steps into an SB3
    ``ReplayBuffer``, as SB3 itself would store them (time-limit truncations marked as timeouts).
    """
    buffer = ReplayBuffer(
        n_transitions, env.observation_space, env.action_space, device="cpu", handle_timeout_termination=True
    )
    observation, _ = env.reset(seed=seed)
    for _ in range(n_transitions):
        action = act(observation)
        next_observation, reward, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
        buffer.add(
            observation[None],
            next_observation[None],
            action[None],
            np.array([reward]),
            np.array([done]),
            [{"TimeLimit.truncated": truncated and not terminated}],
        )
        observation = env.reset()[0] if done else next_observation
    return buffer


def nonparent_reliance(sensitivity: np.ndarray, parents: np.ndarray) -> tuple[float, float, float]:
    """
    ``(mean non-parent sensitivity, mean parent sensitivity, reliance)``, where reliance is the mean over
    predicted variables of their mean non-parent sensitivity divided by their mean parent sensitivity.
    The identity part of a delta model (``d x1_i / d x0_i = 1 + ...``) counts for the parent, as it should.
    """
    if sensitivity.shape != parents.shape:
        raise ValueError(f"Sensitivity {sensitivity.shape} and parent mask {parents.shape} differ in shape.")
    nonparent = np.array([row[~mask].mean() for row, mask in zip(sensitivity, parents)])
    parent = np.array([row[mask].mean() for row, mask in zip(sensitivity, parents)])
    return float(nonparent.mean()), float(parent.mean()), float((nonparent / np.maximum(parent, 1e-12)).mean())


@dataclass
class ShiftData:
    """
    Training data and the two test sets of a policy-shift experiment.

    :param train: Buffer the models are fit on, on chronological rows ``train_ranges[size]`` for each size.
    :param tests: For each of :data:`TESTS`, the buffer and the windows (starts, env columns) scored.
    :param parents: The ground-truth parent mask (testbed only).
    """

    train: ReplayBuffer
    train_ranges: dict[int, tuple[int, int]]
    tests: dict[str, tuple[ReplayBuffer, tuple[np.ndarray, np.ndarray]]]
    parents: np.ndarray | None = None

    def for_seed(self, seed: int) -> "ShiftData":
        """The data of a run of ``seed``: these data, whatever the seed."""
        return self


#: Seed offsets of the testbed's collections for a data seed ``s``: the behaviour-policy training data is collected
#: with seed ``s``, the in-distribution test episodes with ``s + 1000`` and the shifted ones with ``s + 2000``
#: (env resets and policy noise alike). Runs of seeds below 1000 never share an episode.
TESTBED_SEED_OFFSETS = {"train": 0, "in_distribution": 1000, "shifted": 2000}


@dataclass
class SeededTestbedData:
    """
    Testbed data that vary with the run's seed: ``for_seed(s)`` is ``testbed_data(..., seed=s)``, collected on
    first use (the latest seed's data are kept, so the trainers of one seed share them).
    """

    env_id: str
    sizes: tuple[int, ...]
    test_size: int
    length: int
    max_test_windows: int
    _cache: dict[int, ShiftData] = dataclasses.field(default_factory=dict, repr=False)

    def for_seed(self, seed: int) -> ShiftData:
        if seed not in self._cache:
            self._cache.clear()  # one seed's data at a time
            self._cache[seed] = collect_testbed_data(
                self.env_id, self.sizes, self.test_size, self.length, self.max_test_windows, seed
            )
        return self._cache[seed]


#: What a policy-shift run is fit and scored on: fixed data, or testbed data drawn from the run's seed.
ShiftSource = ShiftData | SeededTestbedData


def testbed_data(
    env_id: str, sizes: Sequence[int], test_size: int, length: int, max_test_windows: int, seed: int | None = None
) -> ShiftSource:
    """
    Behaviour-policy training data (the first ``N`` steps for each size), and fresh behaviour and shifted test episodes.

    :param seed: The data seed (:data:`TESTBED_SEED_OFFSETS`). None (default): every run draws its data from its own
        seed (:class:`SeededTestbedData`), so seeds vary the data as well as the models' initialisation and
        minibatches. An integer fixes the data for every run; ``seed=0`` is the data every testbed result measured
        before the data varied was fit and scored on (the stages of ``python -m benchmarks.invariance`` still are).
    """
    if seed is None:
        return SeededTestbedData(env_id, tuple(sizes), test_size, length, max_test_windows)
    return collect_testbed_data(env_id, sizes, test_size, length, max_test_windows, seed)


def collect_testbed_data(
    env_id: str, sizes: Sequence[int], test_size: int, length: int, max_test_windows: int, seed: int
) -> ShiftData:
    """The testbed data of data seed ``seed`` (see :func:`testbed_data`)."""
    train = collect_testbed_buffer(env_id, "behaviour", max(sizes), seed + TESTBED_SEED_OFFSETS["train"])
    tests = {}
    for name in TESTS:
        buffer = collect_testbed_buffer(
            env_id, "behaviour" if name == "in_distribution" else "shifted", test_size, seed + TESTBED_SEED_OFFSETS[name]
        )
        tests[name] = (buffer, held_out_windows(buffer, (0, test_size), length, max_test_windows))
    parents = gym.make(env_id).unwrapped.parents()  # type: ignore[attr-defined]
    return ShiftData(train, {size: (0, size) for size in sizes}, tests, parents)


def buffer_data(buffer: ReplayBuffer, size: int, test_size: int, length: int, max_test_windows: int) -> ShiftData:
    """
    A saved buffer read in time order: fit on the first ``size`` steps, score in distribution on the
    ``test_size`` steps right after them, and under the shift on the last ``test_size`` steps (a later policy).
    """
    n_rows, rows, test_rows = chronological_size(buffer), size // buffer.n_envs, test_size // buffer.n_envs
    if rows + 2 * test_rows > n_rows:
        raise ReplayBufferError(
            f"The buffer holds {n_rows * buffer.n_envs} transitions, fewer than --sizes {size} plus twice --test-size "
            f"{test_size}."
        )
    ranges = {"in_distribution": (rows, rows + test_rows), "shifted": (n_rows - test_rows, n_rows)}
    tests = {name: (buffer, held_out_windows(buffer, span, length, max_test_windows)) for name, span in ranges.items()}
    return ShiftData(buffer, {size: (0, rows)}, tests)


#: A trainer to compare: its spec (a name of ``TRAINERS``, ``module:Class`` or a class) and constructor options.
TrainerChoice = tuple[str | type[ModelTrainer], Mapping[str, Any]]


def shift_run(
    choice: TrainerChoice,
    data: ShiftSource,
    size: int,
    seed: int,
    horizons: Sequence[int],
    config: FitConfig,
    bar: Any = None,
    check_every: int | None = None,
    on_fit: Callable[[int, ModelTrainer, RunningNormalizer], None] | None = None,
) -> tuple[list[dict[str, Any]], dict[str, float] | None, ModelTrainer]:
    """
    One fit and its scores: ``(error rows without the trainer label, reliance row or None, fitted trainer)``.
    Every model gets ``config.updates`` gradient steps whatever the trainer (updates counted per model). ``seed``
    seeds the fit, and picks the data where they vary with it (:class:`SeededTestbedData`).

    :param check_every: Call ``on_fit(updates_done, trainer, normalizer)`` every this many updates (e.g. to
        record the trainer's diagnostics through training).
    """
    spec, options = choice
    data = data.for_seed(seed)
    config = dataclasses.replace(config, updates_per_model=True)
    length = max(horizons)
    trainer, normalizer = fit_trainer(
        resolve_trainer(spec) if isinstance(spec, str) else spec,
        data.train,
        data.train_ranges[size],
        seed,
        config,
        length,
        bar=bar,
        score_every=check_every,
        on_fit=on_fit,
        **options,
    )
    rows = []
    for test, (buffer, (starts, envs)) in data.tests.items():
        windows = gather_windows(buffer, starts, envs, length, device=normalizer.mean.device)
        error = prediction_error(trainer.rollout_model, windows, normalizer)
        rows += [
            {
                "seed": seed,
                "size": size,
                "test": test,
                "horizon": k,
                "error": float(error.normalized[k - 1]),
                "raw_error": float(error.raw[k - 1]),
            }
            for k in horizons
        ]
    reliance = None
    if data.parents is not None:
        buffer, (starts, envs) = data.tests["shifted"]
        sensitivity = input_sensitivity(trainer.rollout_model, gather_windows(buffer, starts, envs, 1), normalizer)
        nonparent, parent, ratio = nonparent_reliance(sensitivity, data.parents)
        reliance = {
            "seed": seed,
            "size": size,
            "nonparent_sensitivity": nonparent,
            "parent_sensitivity": parent,
            "reliance": ratio,
        }
    return rows, reliance, trainer


def policy_shift_experiment(
    data_for_size: Callable[[int], ShiftSource],
    trainers: Mapping[str, TrainerChoice],
    sizes: Sequence[int],
    seeds: Iterable[int],
    horizons: Sequence[int],
    config: FitConfig,
    progress: bool = True,
    done: Callable[[str, int, int], bool] | None = None,
    on_run: Callable[[str, list[dict[str, Any]], dict[str, Any] | None], None] | None = None,
) -> None:
    """
    Every (trainer label, seed, size) run of :func:`shift_run`, passing its rows to ``on_run(label, rows, reliance)``
    as soon as it ends (so nothing finished is lost); runs for which ``done(label, seed, size)`` holds are skipped.
    """
    runs = [(label, seed, size) for size in sorted(sizes) for seed in seeds for label in trainers]
    runs = [run for run in runs if done is None or not done(*run)]
    cache: dict[int, ShiftSource] = {}
    with tqdm(
        total=len(runs) * config.updates, desc="policy shift", unit="update", disable=not progress, mininterval=2.0
    ) as bar:
        for label, seed, size in runs:
            bar.set_postfix(trainer=label, seed=seed, size=str(size), refresh=False)
            if size not in cache:
                cache.clear()
                cache[size] = data_for_size(size)
            rows, reliance, _ = shift_run(trainers[label], cache[size], size, seed, horizons, config)
            bar.update(config.updates)
            if on_run is not None:
                on_run(
                    label,
                    [{"trainer": label, **row} for row in rows],
                    None if reliance is None else {"trainer": label, **reliance},
                )
