"""
Fit model trainers from scratch on the oldest part of a saved buffer and score them on later, held-out data
(the paper's Figure 5: test model error against the number of samples, per horizon).
"""

import importlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from tqdm import tqdm

from sb3_invariant_mbrl.buffers import TransitionWindows, all_window_starts, chronological_rows, gather_windows, sample_windows
from sb3_invariant_mbrl.evaluation import PredictionError, evenly_spaced
from sb3_invariant_mbrl.learned_world_model import RawWindowSampler, WorldModel
from sb3_invariant_mbrl.offline.errors import OfflineInputError
from sb3_invariant_mbrl.offline.replay import ReplayBufferError, TimeSplit, time_split
from sb3_invariant_mbrl.trainers import TRAINERS, ModelTrainer, make_trainer
from sb3_invariant_mbrl.world_model.normalizer import RunningNormalizer

#: Columns of the ``evaluate`` CSV.
EVALUATE_FIELDS = ("trainer", "seed", "size", "horizon", "error", "raw_error")


@dataclass(frozen=True)
class FitConfig:
    """
    How each model is fit: the same for every trainer, seed and data size.

    :param updates: Model updates (``ModelTrainer.update`` calls) per fit.
    :param updates_per_model: Count ``updates`` per dynamics model instead: a trainer whose models take fewer
        than one step per update (``ModelTrainer.model_steps_per_update``; the literal invariant trainer steps
        one of its two models per update) gets proportionally more calls, so that each of its models takes
        about ``updates`` gradient steps, as the MLE model does.
    :param batch_size: Windows per update.
    :param learning_rate: Adam learning rate.
    :param hidden: Width of the encoder's two hidden layers, its output and the GRU.
    :param gru_layers: Stacked GRU layers.
    :param obs_std_bounds: Clip of the normalizer's std, as in SACSVG.
    :param device: Torch device.
    """

    updates: int = 2000
    updates_per_model: bool = False
    batch_size: int = 256
    learning_rate: float = 1e-3
    hidden: int = 128
    gru_layers: int = 1
    obs_std_bounds: tuple[float, float] = (0.1, 10.0)
    device: str = "cpu"

    def trainer_kwargs(self) -> dict[str, Any]:
        dynamics = {
            "encoder_hidden": (self.hidden, self.hidden),
            "latent_dim": self.hidden,
            "gru_hidden": self.hidden,
            "gru_layers": self.gru_layers,
        }
        return {"dynamics_kwargs": dynamics, "learning_rate": self.learning_rate, "batch_size": self.batch_size}


def trainer_label(text: str) -> str:
    """The name a ``--trainers`` entry is reported under: ``LABEL`` of ``LABEL=TRAINER``, else the entry itself."""
    return text.partition("=")[0] if "=" in text else text


def resolve_trainer(name: str) -> str | type[ModelTrainer]:
    """
    A trainer name of :data:`TRAINERS`, or ``"module:Class"`` naming a :class:`ModelTrainer` subclass; either may
    be given a label of its own as ``"LABEL=TRAINER"`` (so one trainer can be compared with itself under other options).

    :raise OfflineInputError: For an unknown name, a malformed or unimportable ``module:Class``, or a class
        that is not a ``ModelTrainer``.
    """
    if "=" in name:
        label, _, name = name.partition("=")
        if not label.isidentifier():
            raise OfflineInputError(
                f"Malformed trainer label {label!r}: write LABEL=TRAINER with LABEL a plain name, e.g. "
                "per_state=invariant_living."
            )
    if ":" not in name:
        if name not in TRAINERS:
            raise OfflineInputError(TRAINERS.unknown(name, " or 'module:Class' for your own ModelTrainer", kind="trainer"))
        return name
    module_name, _, class_name = name.partition(":")
    if not module_name or not class_name.isidentifier():
        raise OfflineInputError(f"Malformed trainer {name!r}: write 'module:Class', e.g. 'my_package.trainers:MyTrainer'.")
    try:
        cls = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError, TypeError, ValueError) as error:  # TypeError: a relative module name
        raise OfflineInputError(
            f"Cannot import trainer {name!r}: {error}. Give 'module:Class' with the module on the Python path."
        ) from error
    if not (isinstance(cls, type) and issubclass(cls, ModelTrainer)):
        raise OfflineInputError(f"{name!r} is not a ModelTrainer subclass.")
    return cls


#: Below this share of valid windows among the candidates, rejection sampling (as in training) would need
#: too many draws; windows are then drawn uniformly from the list of valid ones (the same distribution).
MIN_VALID_SHARE = 0.05


def training_windows(buffer: ReplayBuffer, length: int, time_range: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """
    Every valid training window of ``length`` transitions in ``time_range`` (see :func:`all_window_starts`).

    :raise ReplayBufferError: When there is none (the episodes there are all shorter than ``length`` steps).
    """
    starts, envs = all_window_starts(buffer, length, time_range)
    if len(starts) == 0:
        lo, hi = time_range
        raise ReplayBufferError(
            f"The training rows {lo}:{hi} ({(hi - lo) * buffer.n_envs} transitions over {buffer.n_envs} envs) hold no window "
            "of "
            f"{length} transitions inside one episode: their episodes are shorter. Use larger training sizes or smaller "
            "--horizons."
        )
    return starts, envs


def window_sampler(
    buffer: ReplayBuffer, length: int, time_range: tuple[int, int], rng: np.random.Generator, device: str = "cpu"
) -> RawWindowSampler:
    """
    ``sample(batch_size)``: fresh raw windows drawn only from ``time_range`` (the world model normalizes them).

    :raise ReplayBufferError: When ``time_range`` holds no valid window.
    """
    valid_starts, valid_envs = training_windows(buffer, length, time_range)
    candidates = max(time_range[1] - time_range[0] - length + 1, 1) * buffer.n_envs
    by_rejection = len(valid_starts) >= MIN_VALID_SHARE * candidates

    def sample(batch_size: int) -> TransitionWindows:
        if by_rejection:
            windows = sample_windows(buffer, batch_size, length, device=device, time_range=time_range, rng=rng)
        else:
            picked = rng.integers(0, len(valid_starts), size=batch_size)
            windows = gather_windows(buffer, valid_starts[picked], valid_envs[picked], length, device=device)
        return windows

    return sample


def build_trainer(
    spec: str | type[ModelTrainer], buffer: ReplayBuffer, seed: int, config: FitConfig, **extra: Any
) -> ModelTrainer:
    """A freshly initialized trainer for the buffer's sizes, its weights drawn from ``seed``."""
    th.manual_seed(seed)
    trainer = make_trainer(spec, **config.trainer_kwargs(), **extra)
    trainer.setup(int(buffer.obs_shape[0]), int(buffer.action_dim), config.device)
    return trainer


def calls_per_update(trainer: ModelTrainer, config: FitConfig) -> int:
    """
    ``trainer.update`` calls that make one of ``config.updates``: 1, or with ``updates_per_model`` as many as it takes
    for each dynamics model to take one gradient step (``1 / trainer.model_steps_per_update``).

    :raise OfflineInputError: With ``updates_per_model`` for a trainer that reports no dynamics model, whose
        updates could not be counted per model.
    """
    if not config.updates_per_model:
        return 1
    if not trainer.dynamics_models():
        raise OfflineInputError(
            f"--updates-per-model counts updates per dynamics model, but {type(trainer).__name__}.dynamics_models() returns "
            "none "
            "(its models are not DynamicsModel). Override dynamics_models() to return the models it fits, or leave out "
            "--updates-per-model."
        )
    return max(round(1.0 / trainer.model_steps_per_update), 1)


def check_trainer(name: str, spec: str | type[ModelTrainer], buffer: ReplayBuffer, config: FitConfig, **extra: Any) -> None:
    """
    Build ``spec`` (with its options ``extra``) once before any fit, so that a trainer that cannot be built fails
    before the first run, not during one.
    """
    try:
        trainer = build_trainer(spec, buffer, 0, config, **extra)
    except (TypeError, ValueError) as error:
        options = f" and its --trainer-kwargs {extra}" if extra else ""
        raise OfflineInputError(f"Cannot build trainer {name!r} with the fit options{options}: {error}") from error
    calls_per_update(trainer, config)


def fresh_world_model(
    spec: str | type[ModelTrainer],
    buffer: ReplayBuffer,
    train_range: tuple[int, int],
    seed: int,
    config: FitConfig,
    length: int,
    **trainer_extra: Any,
) -> WorldModel:
    """
    A freshly initialized world model (dynamics only, no heads) to fit on the chronological rows ``train_range``: its
    normalizer holds the statistics of those rows (every env column), and it draws its windows of ``length``
    transitions only there, from ``seed``.
    """
    world_model = WorldModel(
        build_trainer(spec, buffer, seed, config, **trainer_extra),
        int(buffer.obs_shape[0]),
        int(buffer.action_dim),
        sampler=window_sampler(buffer, length, train_range, np.random.default_rng(seed), config.device),
        with_heads=False,
        obs_std_bounds=config.obs_std_bounds,
        device=config.device,
    )
    world_model.observe(buffer.observations[chronological_rows(buffer, *train_range)].reshape(-1, buffer.obs_shape[0]))
    world_model.trainer.set_data_size((train_range[1] - train_range[0]) * buffer.n_envs)
    return world_model


def held_out_windows(
    buffer: ReplayBuffer, time_range: tuple[int, int], length: int, max_windows: int
) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_windows`` valid windows spread evenly over the held-out rows (a fixed test set)."""
    starts, envs = all_window_starts(buffer, length, time_range)
    if len(starts) == 0:
        raise ReplayBufferError(
            f"The held-out rows {time_range[0]}:{time_range[1]} hold no window of {length} transitions inside one "
            "episode. Use a larger --test-size or smaller --horizons."
        )
    keep = evenly_spaced(len(starts), max_windows)
    return starts[keep], envs[keep]


def fit_world_model(
    world_model: WorldModel,
    config: FitConfig,
    bar: Any = None,
    score_every: int | None = None,
    on_fit: Callable[[int, WorldModel], None] | None = None,
) -> WorldModel:
    """
    Fit ``world_model`` (a :func:`fresh_world_model`) for ``config.updates`` updates (see :class:`FitConfig`).

    :param score_every: Call ``on_fit(updates_done, world_model)`` every this many updates and at the end.
    :return: The fitted world model.
    """
    calls = calls_per_update(world_model.trainer, config)
    if bar is not None and calls > 1:
        bar.total += config.updates * (calls - 1)
        bar.refresh()
    step = score_every or config.updates
    done = 0
    while done < config.updates:
        chunk = min(step, config.updates - done)
        for _ in range(chunk * calls):
            world_model.update()
            if bar is not None:
                bar.update(1)
        done += chunk
        if on_fit is not None:
            on_fit(done, world_model)
    return world_model


def fit_trainer(
    spec: str | type[ModelTrainer],
    buffer: ReplayBuffer,
    train_range: tuple[int, int],
    seed: int,
    config: FitConfig,
    length: int,
    bar: Any = None,
    score_every: int | None = None,
    on_fit: Callable[[int, ModelTrainer, RunningNormalizer], None] | None = None,
    **trainer_extra: Any,
) -> tuple[ModelTrainer, RunningNormalizer]:
    """
    :func:`fit_world_model` on a :func:`fresh_world_model`, for callers that work with its trainer and normalizer:
    ``on_fit(updates_done, trainer, normalizer)``.

    :return: The fitted trainer and its normalizer.
    """

    def report(done: int, world_model: WorldModel) -> None:
        if on_fit is not None:
            on_fit(done, world_model.trainer, world_model.normalizer)

    world_model = fresh_world_model(spec, buffer, train_range, seed, config, length, **trainer_extra)
    fit_world_model(world_model, config, bar=bar, score_every=score_every, on_fit=report)
    return world_model.trainer, world_model.normalizer


def fit_and_score(
    spec: str | type[ModelTrainer],
    buffer: ReplayBuffer,
    split: TimeSplit,
    seed: int,
    config: FitConfig,
    length: int,
    test_starts: tuple[np.ndarray, np.ndarray],
    variables: Sequence[int] | None = None,
    bar: Any = None,
    score_every: int | None = None,
    on_score: Callable[[int, PredictionError], None] | None = None,
    **trainer_extra: Any,
) -> PredictionError:
    """
    Fit a :func:`fresh_world_model` on ``split.train``, then score its rollout model on the held-out windows.

    :param score_every: Also score every this many updates, passing ``(updates_done, error)`` to ``on_score``.
    :return: The error after the last update.
    """
    test_windows = gather_windows(buffer, *test_starts, length, device=config.device)
    scores: list[PredictionError] = []

    def score(done: int, world_model: WorldModel) -> None:
        if on_score is not None or done == config.updates:
            scores.append(world_model.prediction_error(test_windows, variables=variables))
            if on_score is not None:
                on_score(done, scores[-1])

    world_model = fresh_world_model(spec, buffer, split.train, seed, config, length, **trainer_extra)
    fit_world_model(world_model, config, bar=bar, score_every=score_every, on_fit=score)
    return scores[-1]


def evaluate_trainers(
    buffer: ReplayBuffer,
    trainers: Sequence[str],
    sizes: Sequence[int],
    seeds: Iterable[int] = (0, 1, 2),
    horizons: Sequence[int] = (1, 3, 5),
    test_size: int = 1000,
    test_slice: str = "end",
    config: FitConfig = FitConfig(),
    max_test_windows: int = 2000,
    progress: bool = True,
    trainer_kwargs: Mapping[str, dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """
    For every trainer, seed and data size ``N``: fit on the first ``N`` transitions in time order with windows
    of ``max(horizons)`` transitions and score the ``k``-step error for each ``k`` in ``horizons`` on the
    held-out slice (see :func:`~sb3_invariant_mbrl.offline.replay.time_split`).

    :param trainer_kwargs: Options of each trainer, by its label (``--trainer-kwargs``); every trainer is built with
        them once before the first fit.
    :return: One row per (trainer, seed, size, horizon) with the columns of :data:`EVALUATE_FIELDS`.
    """
    seeds, sizes = list(seeds), sorted(sizes)
    specs = {trainer_label(name): resolve_trainer(name) for name in trainers}
    options = {label: dict((trainer_kwargs or {}).get(label, {})) for label in specs}
    length = max(horizons)
    splits = {size: time_split(buffer, size, test_size, test_slice, largest_train_size=max(sizes)) for size in sizes}
    for size, split in splits.items():
        if split.train[1] < length:
            raise ReplayBufferError(
                f"Size {size} gives {split.train[1]} steps per env, fewer than the window length {length}."
            )
    test_sets = {size: held_out_windows(buffer, split.test, length, max_test_windows) for size, split in splits.items()}
    for split in splits.values():
        training_windows(buffer, length, split.train)
    for name, spec in specs.items():
        check_trainer(name, spec, buffer, config, **options[name])
    rows: list[dict[str, Any]] = []
    runs = [(name, seed, size) for name in specs for seed in seeds for size in sizes]
    with tqdm(total=len(runs) * config.updates, desc="evaluate", unit="update", disable=not progress, mininterval=2.0) as bar:
        for name, seed, size in runs:
            bar.set_postfix(trainer=name, seed=seed, size=str(size), refresh=False)
            split, test_set = splits[size], test_sets[size]
            error = fit_and_score(specs[name], buffer, split, seed, config, length, test_set, bar=bar, **options[name])
            for horizon in horizons:
                rows.append(
                    {
                        "trainer": name,
                        "seed": seed,
                        "size": size,
                        "horizon": horizon,
                        "error": float(error.normalized[horizon - 1]),
                        "raw_error": float(error.raw[horizon - 1]),
                    }
                )
    return rows
