"""Callbacks for the world model of :class:`~sb3_invariant_mbrl.SACSVG`: model test-error logging."""

import warnings

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Image

from sb3_invariant_mbrl.buffers import all_window_starts, chronological_size, gather_windows
from sb3_invariant_mbrl.evaluation import evenly_spaced
from sb3_invariant_mbrl.learned_world_model import WorldModelSnapshot
from sb3_invariant_mbrl.sensitivity import input_sensitivity, sensitivity_image
from sb3_invariant_mbrl.world_model.dynamics import DynamicsModel


class ModelTestErrorCallback(BaseCallback):
    """
    Log the open-loop test error of the world model(s) on data they have never been trained on.

    Every ``eval_freq`` calls, the callback scores the copy of each dynamics model that it froze at its
    previous evaluation, on the transitions collected since then, and then freezes fresh copies. Those
    transitions come from the newest policies and were written to the buffer after the copy was taken, so
    the copy cannot have trained on any of them: this is the model's generalization to new policy data, one
    ``eval_freq`` ahead in time. (Scoring the live model on its newest data would not be held out: SB3 trains
    every step and samples the buffer uniformly, so recent transitions may already be in its training batches.)
    The frozen copy keeps the observation normalizer of its time too. The first evaluation only takes the
    copies, so the first values appear after ``2 * eval_freq`` calls. The numbers therefore describe models
    ``eval_freq`` calls old; keep ``eval_freq`` small against the length of training.

    It logs, through the algorithm's logger (TensorBoard, CSV, stdout), for ``k = 1..horizon``, and dumps the
    log at each evaluation, at its own step, as SB3's ``EvalCallback`` does:

    - ``model_error/<name>/h<k>``: mean squared ``k``-step error on normalized states;
    - ``model_error_raw/<name>/h<k>``: the same in the observation's own units;
    - ``model_error/n_windows``: number of held-out windows scored;
    - ``model_error/<diagnostic>``: the trainer's latest ``diagnostics`` (the invariant trainer's
      ``invariance_grad_ratio``, ``invariance_raw_grad_ratio``, ``invariance_weight``,
      ``critic_similarity_spread``), so that a dead invariance term shows next to the error it should change.

    ``<name>`` is each dynamics model of the trainer (``world_model.dynamics_models()``, a leading
    ``model_`` dropped): ``model`` for the MLE trainer, ``f`` and ``h`` for the invariant one. Each window is
    a run of ``horizon`` consecutive transitions of one env within one episode, lying wholly in the new rows.

    Works with any algorithm that has a ``world_model`` (a :class:`~sb3_invariant_mbrl.learned_world_model.WorldModel`),
    such as ``SACSVG`` with ``horizon >= 1``; with ``horizon=0`` (plain SAC, no world model) it warns once and logs
    nothing, so that one yml entry serves every horizon. From an rl-zoo yml: ``callback:
    sb3_invariant_mbrl.callbacks.ModelTestErrorCallback``
    (with keyword arguments, e.g. ``- sb3_invariant_mbrl.callbacks.ModelTestErrorCallback: {eval_freq: 1000}``).

    :param eval_freq: Evaluate every ``eval_freq`` calls of the callback (one call per ``env.step()``, i.e.
        ``n_envs`` transitions; the held-out data are the ``eval_freq`` newest rows of every env).
    :param horizon: Largest prediction horizon scored; by default the model's training window length
        (``model._window_length``, i.e. ``model_horizon`` or ``horizon``).
    :param max_windows: At most this many windows, spread evenly over the new rows, are scored.
    :param log_sensitivity: Also log, as a TensorBoard image ``model_error/<name>/input_sensitivity``, each frozen
        model's input sensitivity on the same held-out transitions: the heat map of the mean ``|d change_i / d input_j|``
        that ``python -m sb3_invariant_mbrl.offline parents`` draws (one backward pass per state variable, so it costs
        more on large states). The latest matrices stay in ``last_sensitivity``.
    :param verbose: Verbosity level: 0 no output, 1 a line per evaluation.
    """

    def __init__(
        self,
        eval_freq: int = 1000,
        horizon: int | None = None,
        max_windows: int = 1000,
        log_sensitivity: bool = False,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose=verbose)
        if eval_freq < 1:
            raise ValueError(f"eval_freq must be >= 1, got {eval_freq}.")
        if horizon is not None and horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}.")
        self.eval_freq = eval_freq
        self.horizon = horizon
        self.max_windows = max_windows
        self.log_sensitivity = log_sensitivity
        self.last_sensitivity: dict[str, np.ndarray] = {}
        self._frozen: WorldModelSnapshot | None = None
        self._frozen_at_call = 0
        self._inactive = False

    def _init_callback(self) -> None:
        world_model = getattr(self.model, "world_model", None)
        self._inactive = world_model is None and getattr(self.model, "horizon", None) == 0
        if self._inactive:
            base_name = getattr(self.model, "base_name", "SAC")
            warnings.warn(
                f"{type(self).__name__}: horizon=0 is plain {base_name} with no world model; no model error is logged.",
                UserWarning,
                stacklevel=2,
            )
            return
        if world_model is None:
            raise ValueError(
                f"{type(self).__name__} needs an algorithm with a world model (SACSVG or TQCSVG with horizon >= 1); "
                f"{type(self.model).__name__} has no world_model."
            )
        if self.horizon is None:
            self.horizon = int(getattr(self.model, "_window_length", 1))
        self._frozen = None

    def _freeze(self) -> None:
        """Keep copies of every dynamics model and of the normalizer as they are now."""
        self._frozen = self.model.world_model.snapshot()
        self._frozen_at_call = self.n_calls

    def _on_step(self) -> bool:
        if self._inactive or self.n_calls % self.eval_freq != 0:
            return True
        if self._frozen is not None:
            self._log_test_error()
        self._freeze()
        return True

    def _held_out_windows(self) -> tuple[np.ndarray, np.ndarray]:
        """Windows lying wholly in the rows written since the models were frozen."""
        buffer = self.model.replay_buffer
        n_rows = chronological_size(buffer)
        # SB3 calls the callback before storing the current step's transition, so the rows written since the
        # copy are exactly as many as the calls since then; a buffer smaller than that keeps only the newest.
        new_rows = min(self.n_calls - self._frozen_at_call, n_rows)
        starts, envs = all_window_starts(buffer, self.horizon, (n_rows - new_rows, n_rows))
        keep = evenly_spaced(len(starts), self.max_windows)
        return starts[keep], envs[keep]

    def _log_test_error(self) -> None:
        starts, envs = self._held_out_windows()
        if len(starts) == 0:
            warnings.warn(
                f"{type(self).__name__}: no window of {self.horizon} transitions within one episode among the last "
                f"{self.eval_freq} steps; nothing logged. Use a larger eval_freq or a smaller horizon.",
                RuntimeWarning,
                stacklevel=2,
            )
            return
        assert self._frozen is not None
        self.logger.record("model_error/n_windows", len(starts))
        for key, value in getattr(self.model.world_model.trainer, "diagnostics", {}).items():
            self.logger.record(f"model_error/{key}", float(value))
        device = self._frozen.normalizer.mean.device
        errors = self._frozen.prediction_errors(gather_windows(self.model.replay_buffer, starts, envs, self.horizon, device))
        for model_name, error in errors.items():
            name = model_name.removeprefix("model_")
            for k in range(1, self.horizon + 1):
                self.logger.record(f"model_error/{name}/h{k}", float(error.normalized[k - 1]))
                self.logger.record(f"model_error_raw/{name}/h{k}", float(error.raw[k - 1]))
            if self.log_sensitivity:
                self._log_sensitivity(name, self._frozen.models[model_name], starts, envs)
            if self.verbose >= 1:
                print(
                    f"model test error of {name} at {self.num_timesteps} steps: h1={error.normalized[0]:.4g}, "
                    f"h{self.horizon}={error.normalized[-1]:.4g}"
                )
        # SB3 dumps only every log_interval episodes and a later record overwrites this one: dump it now
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)

    def _log_sensitivity(self, name: str, model: DynamicsModel, starts: np.ndarray, envs: np.ndarray) -> None:
        assert self._frozen is not None
        normalizer = self._frozen.normalizer
        windows = gather_windows(self.model.replay_buffer, starts, envs, 1, device=normalizer.mean.device)
        matrix = input_sensitivity(model, windows, normalizer, of="change")
        self.last_sensitivity[name] = matrix
        image = sensitivity_image(matrix, model.obs_dim, title=f"{name} at {self.num_timesteps} steps")
        self.logger.record(
            f"model_error/{name}/input_sensitivity", Image(image, "HWC"), exclude=("stdout", "log", "json", "csv")
        )
