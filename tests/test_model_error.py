"""Model test error: the scoring function, the training callback, saved-buffer reading and the offline CLI."""

import csv
import os
import pickle
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.logger import configure
from stable_baselines3.common.save_util import save_to_pkl

from sb3_invariant_mbrl import SACSVG
from sb3_invariant_mbrl.buffers import TransitionWindows, all_window_starts, gather_windows
from sb3_invariant_mbrl.callbacks import ModelTestErrorCallback
from sb3_invariant_mbrl.evaluation import prediction_error
from sb3_invariant_mbrl.offline import ReplayBufferError, joint_observation_indices, load_replay_buffer, summarize, time_split
from sb3_invariant_mbrl.offline.cli import main
from sb3_invariant_mbrl.offline.evaluate import FitConfig, fresh_world_model
from sb3_invariant_mbrl.offline.mask import HUMANOID_SCHEMES, mask_dynamics_inputs, masked_indices
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics
from sb3_invariant_mbrl.world_model.normalizer import RunningNormalizer

ROOT = Path(__file__).resolve().parents[1]
OBS_SPACE = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
ACTION_SPACE = spaces.Box(-1, 1, shape=(1,), dtype=np.float32)


def step_buffer(
    buffer_size: int, n_envs: int, n_steps: int, terminate: set[int] = frozenset(), truncate: set[int] = frozenset()
) -> ReplayBuffer:
    """A buffer whose observation is ``[global step, env]``; episodes end at the given steps (in every env)."""
    buffer = ReplayBuffer(buffer_size, OBS_SPACE, ACTION_SPACE, device="cpu", n_envs=n_envs)
    for step in range(n_steps):
        obs = np.array([[step, env] for env in range(n_envs)], dtype=np.float32)
        done = step in terminate or step in truncate
        infos = [{"TimeLimit.truncated": step in truncate} for _ in range(n_envs)]
        buffer.add(obs, obs + [1.0, 0.0], np.zeros((n_envs, 1)), np.zeros(n_envs), np.full(n_envs, done), infos)
    return buffer


def saved(buffer: object, path: Path) -> Path:
    save_to_pkl(path, buffer)
    return path


def linear_system_buffer(n_steps: int = 1200, episode: int = 100, seed: int = 0) -> ReplayBuffer:
    """Transitions of a stable 3-d linear system under random actions, episodes truncated every ``episode`` steps."""
    rng = np.random.default_rng(seed)
    a_matrix = np.array([[0.9, 0.1, 0.0], [-0.1, 0.9, 0.0], [0.0, 0.0, 0.8]])
    b_matrix = np.array([[0.0], [0.5], [0.3]])
    buffer = ReplayBuffer(n_steps, spaces.Box(-np.inf, np.inf, (3,)), ACTION_SPACE, device="cpu")
    obs = rng.normal(size=3)
    for step in range(n_steps):
        action = rng.uniform(-1, 1, size=1)
        next_obs = a_matrix @ obs + b_matrix @ action
        done = (step + 1) % episode == 0
        buffer.add(obs[None], next_obs[None], action[None], np.zeros(1), np.array([done]), [{"TimeLimit.truncated": done}])
        obs = rng.normal(size=3) if done else next_obs
    return buffer


# ---------------------------------------------------------------- the scoring function


def test_k_step_error_of_a_model_that_predicts_no_change_is_the_squared_k_step_displacement():
    dynamics = RecurrentDynamics(2, 1, encoder_hidden=(8,), latent_dim=8, gru_hidden=8, gru_layers=1)
    th.nn.init.zeros_(dynamics.decoder[0].weight)  # delta = 0: x_k = x_0 for every k
    steps = th.arange(4, dtype=th.float32)[:, None, None]  # x_t = t * (1, 3) for both windows
    windows = TransitionWindows(
        observations=(steps * th.tensor([1.0, 3.0])).expand(4, 2, 2).clone(),
        actions=th.zeros(3, 2, 1),
        rewards=th.zeros(3, 2),
        terminated=th.zeros(3, 2),
    )
    normalizer = RunningNormalizer(2)
    normalizer.std.fill_(2.0)
    error = prediction_error(dynamics, windows, normalizer)
    k = np.arange(1, 4)
    np.testing.assert_allclose(error.raw, (k**2 * 1 + k**2 * 9) / 2, rtol=1e-6)  # mean over the 2 variables
    np.testing.assert_allclose(error.normalized, error.raw / 4, rtol=1e-6)  # std 2 in every variable
    np.testing.assert_allclose(prediction_error(dynamics, windows, normalizer, variables=[1]).raw, 9 * k**2, rtol=1e-6)
    assert error.n_windows == 2


# ---------------------------------------------------------------- the callback


def _learn_with_callback(tmp_path: Path, tiny_kwargs, trainer: str) -> tuple[SACSVG, list[dict[str, str]]]:
    model = SACSVG("Pendulum-v1", **tiny_kwargs(model_trainer=trainer))
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300, callback=ModelTestErrorCallback(eval_freq=100), log_interval=1)
    with (tmp_path / "progress.csv").open() as file:
        return model, list(csv.DictReader(file))


@pytest.mark.parametrize(("trainer", "names"), [("mle", {"model"}), ("invariant", {"f", "h"})])
def test_callback_logs_every_horizon_of_every_dynamics_model(tmp_path, tiny_kwargs, trainer, names):
    model, rows = _learn_with_callback(tmp_path, tiny_kwargs, trainer)
    assert len(model.model_trainer.dynamics_models()) == len(names)
    evaluations = [row for row in rows if row.get("model_error/n_windows")]
    # one dump per scoring evaluation, at its own step (the first, at call 100, only freezes the copies)
    assert [int(float(row["time/total_timesteps"])) for row in evaluations] == [200, 300]
    for row in evaluations:
        for name in names:
            for k in (1, 2, 3):  # horizon=3: the model's training window
                for prefix in ("model_error", "model_error_raw"):
                    value = float(row[f"{prefix}/{name}/h{k}"])
                    assert np.isfinite(value) and value > 0
    # held out = the 100 rows written since the copy; at call 200 no episode end inside: 100 - 3 + 1 windows;
    # at call 300 the first of them ends Pendulum's first (200-step) episode, so one window fewer
    assert [int(float(row["model_error/n_windows"])) for row in evaluations] == [98, 97]
    last = evaluations[-1]
    assert float(last[f"model_error/{sorted(names)[0]}/h3"]) > float(last[f"model_error/{sorted(names)[0]}/h1"])


def test_every_evaluation_reaches_tensorboard_at_its_own_step(tmp_path, tiny_kwargs):
    event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    model = SACSVG("Pendulum-v1", **tiny_kwargs(tensorboard_log=str(tmp_path)))
    model.learn(300, callback=ModelTestErrorCallback(eval_freq=50), tb_log_name="run")  # SB3 logs every 4 episodes
    (run,) = tmp_path.iterdir()
    events = event_accumulator.EventAccumulator(str(run))
    events.Reload()
    for tag in ("model_error/model/h1", "model_error_raw/model/h3", "model_error/n_windows"):
        assert [event.step for event in events.Scalars(tag)] == [100, 150, 200, 250, 300], tag


def test_callback_refuses_an_algorithm_without_a_world_model():
    model = SAC("MlpPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs=dict(net_arch=[8]))
    with pytest.raises(ValueError, match="needs an algorithm with a world model"):
        ModelTestErrorCallback().init_callback(model)


def test_callback_steps_aside_at_horizon_0_with_a_warning(tmp_path, tiny_kwargs):
    model = SACSVG("Pendulum-v1", **tiny_kwargs(horizon=0))
    model.set_logger(configure(str(tmp_path), ["csv"]))
    with pytest.warns(UserWarning, match="horizon=0 is plain SAC with no world model; no model error is logged"):
        model.learn(150, callback=ModelTestErrorCallback(eval_freq=20), log_interval=1)
    assert model.num_timesteps == 150
    assert "model_error" not in (tmp_path / "progress.csv").read_text()


def test_rl_zoo_builds_the_callback_from_a_yml_callback_entry():
    utils = pytest.importorskip("rl_zoo3.utils")
    name = "sb3_invariant_mbrl.callbacks.ModelTestErrorCallback"
    (with_kwargs,) = utils.get_callback_list({"callback": [{name: {"eval_freq": 500}}]})
    (plain,) = utils.get_callback_list({"callback": name})
    assert isinstance(with_kwargs, ModelTestErrorCallback) and with_kwargs.eval_freq == 500
    assert (plain.eval_freq, plain.horizon, plain.max_windows) == (1000, None, 1000)


# ---------------------------------------------------------------- reading saved buffers


def test_a_wrapped_buffer_is_read_oldest_first(tmp_path):
    path = saved(step_buffer(5, 1, 8), tmp_path / "ring.pkl")  # capacity 5, 8 steps: rows hold 5,6,7,3,4
    buffer = load_replay_buffer(path)
    starts, envs = all_window_starts(buffer, 1)
    windows = gather_windows(buffer, starts, envs, 1)
    assert windows.observations[0, :, 0].tolist() == [3, 4, 5, 6, 7]
    assert windows.observations[1, :, 0].tolist() == [4, 5, 6, 7, 8]
    assert summarize(buffer).wrapped and summarize(buffer).transitions == 5


def test_two_env_columns_are_read_as_separate_time_series(tmp_path):
    buffer = load_replay_buffer(saved(step_buffer(20, 2, 6), tmp_path / "two.pkl"))  # 10 rows x 2 envs
    windows = gather_windows(buffer, np.array([2]), np.array([1]), 3)
    assert windows.observations[:, 0].tolist() == [[2, 1], [3, 1], [4, 1], [5, 1]]
    split = time_split(buffer, train_size=6, test_size=4)  # 6 transitions = 3 rows; the last 2 rows held out
    assert (split.train, split.test) == ((0, 3), (4, 6))
    assert summarize(buffer).transitions == 12


def test_termination_and_time_limit_truncation_are_told_apart(tmp_path):
    buffer = load_replay_buffer(saved(step_buffer(10, 1, 10, terminate={2}, truncate={6}), tmp_path / "ends.pkl"))
    starts, envs = all_window_starts(buffer, 3)
    assert starts.tolist() == [0, 3, 4, 7]  # a window may end at an episode end (rows 2, 6), never run past one
    windows = gather_windows(buffer, starts, envs, 3)
    assert windows.terminated[:-1].sum() == 0
    # the window ending by termination (row 2) is terminal; the one ending by truncation (row 6) is not
    assert windows.terminated[-1].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert windows.observations[-1, :, 0].tolist() == [3, 6, 7, 10]  # the real next observation at each end
    assert (summarize(buffer).terminations, summarize(buffer).truncations) == (1, 1)


def test_training_windows_and_normalizer_use_only_the_training_rows():
    buffer = step_buffer(100, 1, 100)
    world_model = fresh_world_model("mle", buffer, (0, 10), 0, FitConfig(hidden=8), 3)
    normalizer = world_model.normalizer
    assert normalizer.mean[0].item() == pytest.approx(4.5)
    steps = normalizer.denormalize(world_model.sample(500).observations)[..., 0]
    assert steps.max().item() == pytest.approx(10.0)  # the next state of row 9, the last training row


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("text", "is not a pickled SB3 replay buffer"),
        ("pickle", "not an SB3 ReplayBuffer"),
        ("dict_buffer", "dict observations"),
        ("optimized", "optimize_memory_usage=True"),
        ("empty", "is empty"),
        ("missing", "No replay buffer at"),
    ],
)
def test_a_file_that_is_not_a_usable_buffer_gets_a_clear_error(tmp_path, content, message):
    path = tmp_path / "file.pkl"
    if content == "text":
        path.write_text("time,reward\n0,1.0\n")
    elif content == "pickle":
        path.write_bytes(pickle.dumps({"observations": [1, 2, 3]}))
    elif content == "dict_buffer":
        save_to_pkl(path, DictReplayBuffer(10, spaces.Dict({"x": OBS_SPACE}), ACTION_SPACE, device="cpu"))
    elif content == "optimized":
        save_to_pkl(
            path,
            ReplayBuffer(
                10, OBS_SPACE, ACTION_SPACE, device="cpu", optimize_memory_usage=True, handle_timeout_termination=False
            ),
        )
    elif content == "empty":
        save_to_pkl(path, ReplayBuffer(10, OBS_SPACE, ACTION_SPACE, device="cpu"))
    with pytest.raises(ReplayBufferError, match=message):
        load_replay_buffer(path)


def test_a_buffer_too_small_for_the_sizes_asked_gets_a_clear_error_from_the_cli(tmp_path, capsys):
    path = saved(step_buffer(50, 1, 50), tmp_path / "small.pkl")
    assert (
        main(
            ["evaluate", str(path), "--sizes", "40", "--test-size", "20", "--no-progress", "--output", str(tmp_path / "e.csv")]
        )
        == 2
    )
    assert "holds 50 transitions" in capsys.readouterr().err


# ---------------------------------------------------------------- evaluate and mask


def test_evaluate_writes_one_row_per_trainer_seed_size_and_horizon_and_a_figure(tmp_path):
    path = saved(linear_system_buffer(), tmp_path / "linear.pkl")
    out = tmp_path / "errors.csv"
    trainers = ["mle", "invariant", "sb3_invariant_mbrl.trainers.mle:MLEModelTrainer"]
    argv = [
        "evaluate",
        str(path),
        "--trainers",
        *trainers,
        "--sizes",
        "200",
        "600",
        "--test-size",
        "400",
        "--horizons",
        "1",
        "3",
        "--seeds",
        "0",
        "1",
        "--updates",
        "15",
        "--hidden",
        "16",
        "--batch-size",
        "16",
        "--output",
        str(out),
        "--no-progress",
    ]
    assert main(argv) == 0
    with out.open() as file:
        rows = list(csv.DictReader(file))
    assert list(rows[0]) == ["trainer", "seed", "size", "horizon", "error", "raw_error"]
    assert len(rows) == 3 * 2 * 2 * 2
    assert all(np.isfinite(float(row["error"])) and float(row["raw_error"]) > 0 for row in rows)
    by_key = {(row["trainer"], row["seed"], row["size"], row["horizon"]): float(row["error"]) for row in rows}
    # the class given by path is the same trainer as "mle", with the same seeds: identical numbers
    assert by_key[("mle", "1", "600", "3")] == by_key[(trainers[2], "1", "600", "3")]
    assert out.with_suffix(".png").stat().st_size > 10_000


def test_mask_indices_are_read_from_humanoid_v4s_mujoco_model():
    env = gym.make("Humanoid-v4")
    model, data = env.unwrapped.model, env.unwrapped.data
    knee = model.joint("left_knee").id
    indices = joint_observation_indices(env, ["left_knee"])["left_knee"]
    assert indices.qpos == (model.jnt_qposadr[knee] - 2,)  # the observation drops qpos[0:2]
    assert indices.qvel == (model.nq - 2 + model.jnt_dofadr[knee],)
    observation, *_ = env.step(env.action_space.sample())
    assert observation[indices.qpos[0]] == data.qpos[model.jnt_qposadr[knee]]
    assert observation[indices.qvel[0]] == data.qvel[model.jnt_dofadr[knee]]
    masks = masked_indices(env, HUMANOID_SCHEMES)
    assert {scheme: len(masked) for scheme, masked in masks.items()} == {"No_Mask": 0, "Mask": 3 + 3, "Mask_2": 4 + 4}
    assert indices.qpos[0] in masks["Mask_2"] and indices.qpos[0] not in masks["Mask"]
    env.close()


def test_a_masked_input_reaches_the_prediction_only_through_the_skip_connection():
    th.manual_seed(0)
    dynamics = mask_dynamics_inputs(
        RecurrentDynamics(4, 1, encoder_hidden=(8,), latent_dim=8, gru_hidden=8, gru_layers=1), [1, 3]
    )
    x0, actions = th.randn(5, 4), th.randn(1, 5, 1)
    shifted = x0 + th.tensor([0.0, 2.0, 0.0, -1.0])
    change = dynamics.rollout(shifted, 1, actions=actions).states[1] - dynamics.rollout(x0, 1, actions=actions).states[1]
    th.testing.assert_close(change, shifted - x0)
    visible = x0 + th.tensor([1.0, 0.0, 0.0, 0.0])
    assert not th.allclose(
        dynamics.rollout(visible, 1, actions=actions).states[1] - dynamics.rollout(x0, 1, actions=actions).states[1],
        visible - x0,
    )


# ---------------------------------------------------------------- the notebook


def test_the_model_error_notebook_executes(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    from jupyter_client.kernelspec import find_kernel_specs

    if "python3" not in find_kernel_specs():
        subprocess.run([sys.executable, "-m", "ipykernel", "install", "--sys-prefix"], check=True)
    notebook = nbformat.read(ROOT / "notebooks" / "model_error.ipynb", as_version=4)
    assert all(cell.get("outputs", []) == [] for cell in notebook.cells), "the notebook is stored with outputs cleared"
    os.environ["MODEL_ERROR_WORKDIR"] = str(tmp_path)
    try:
        nbclient.NotebookClient(
            notebook, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
        ).execute()
    finally:
        del os.environ["MODEL_ERROR_WORKDIR"]
    assert (tmp_path / "model_error.csv").exists() and (tmp_path / "mask.png").exists()


def test_callback_logs_the_invariant_trainers_diagnostics_at_each_evaluation(tmp_path, tiny_kwargs):
    event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    from sb3_invariant_mbrl import InvariantSACSVG

    model = InvariantSACSVG(
        "Pendulum-v1",
        model_trainer_kwargs=dict(critic_hidden=(16,), diagnostics_every=1),
        **tiny_kwargs(tensorboard_log=str(tmp_path)),
    )
    trainer, history = model.model_trainer, []
    update = trainer.update

    def recording_update(sample):
        metrics = update(sample)
        history.append(trainer.diagnostics["critic_similarity_spread"])
        return metrics

    trainer.update = recording_update
    model.learn(250, callback=ModelTestErrorCallback(eval_freq=50), tb_log_name="run")
    (run,) = tmp_path.iterdir()
    events = event_accumulator.EventAccumulator(str(run))
    events.Reload()
    ratios = events.Scalars("model_error/invariance_grad_ratio")
    assert [event.step for event in ratios] == [150, 200, 250]  # at 100 no model update has run yet (learning_starts)
    assert all(event.value > 0 for event in ratios)
    # each logged value is the trainer's measurement of that time, not a stale or made-up one
    spreads = [event.value for event in events.Scalars("model_error/critic_similarity_spread")]
    assert len(set(spreads)) == 3 and all(min(abs(value - seen) for seen in history) < 1e-6 for value in spreads)
