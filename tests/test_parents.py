"""Learned parents: the input-sensitivity matrix, the offline ``parents`` command and the callback's TensorBoard image."""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.save_util import save_to_pkl

from sb3_invariant_mbrl import SACSVG
from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.callbacks import ModelTestErrorCallback
from sb3_invariant_mbrl.offline import parents
from sb3_invariant_mbrl.offline.cli import main
from sb3_invariant_mbrl.offline.mask import joint_observation_indices
from sb3_invariant_mbrl.sensitivity import input_sensitivity
from sb3_invariant_mbrl.world_model.normalizer import RunningNormalizer


def known_dynamics_buffer(n_steps: int = 600, seed: int = 0) -> ReplayBuffer:
    """Independent inputs each step; the change of x0 is 0.8 a, the change of x1 is 0.8 x0, x2 never changes."""
    rng = np.random.default_rng(seed)
    space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
    buffer = ReplayBuffer(n_steps, space, spaces.Box(-1, 1, shape=(1,), dtype=np.float32), device="cpu")
    for _ in range(n_steps):
        obs = rng.normal(size=(1, 3)).astype(np.float32)
        action = rng.uniform(-1, 1, size=(1, 1)).astype(np.float32)
        next_obs = obs + np.array([[0.8 * action[0, 0], 0.8 * obs[0, 0], 0.0]], dtype=np.float32)
        buffer.add(obs, next_obs, action, np.zeros(1), np.zeros(1), [{}])
    return buffer


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


FIT = ["--updates", "300", "--hidden", "16", "--batch-size", "64", "--lr", "3e-3", "--test-size", "100", "--no-progress"]


def test_sensitivity_of_the_change_drops_the_delta_models_identity():
    class LinearModel:
        def rollout(self, x0, horizon, actions):
            return SimpleNamespace(states=th.stack([x0, x0 @ w.T + actions[0] @ v.T]))

    w, v = th.tensor([[0.25, -2.0], [0.5, 3.0]]), th.tensor([[3.0], [-1.0]])
    normalizer = RunningNormalizer(2, 0.0, 100.0)
    observations = th.randn(2, 40, 2)
    normalizer.update(observations.reshape(-1, 2).numpy())
    windows = TransitionWindows(observations, th.rand(1, 40, 1), th.zeros(1, 40), th.zeros(1, 40))
    state = input_sensitivity(LinearModel(), windows, normalizer, of="state")
    change = input_sensitivity(LinearModel(), windows, normalizer, of="change")
    np.testing.assert_allclose(state, np.abs(th.cat([w, v], dim=1).numpy()), rtol=1e-6)
    np.testing.assert_allclose(change, np.abs(th.cat([w - th.eye(2), v], dim=1).numpy()), rtol=1e-6)


def test_parents_command_finds_the_inputs_each_variable_depends_on_and_resumes(tmp_path, capsys, monkeypatch):
    source, output = tmp_path / "known.pkl", tmp_path / "out" / "parents.npz"
    save_to_pkl(source, known_dynamics_buffer())
    code, out, err = run_cli(
        ["parents", str(source), "--trainers", "mle", "--seeds", "0", "--output", str(output), *FIT], capsys
    )
    assert code == 0, err
    runs = parents.load_runs(output)
    assert list(runs) == ["mle__seed0"] and runs["mle__seed0"].shape == (3, 4)
    matrix = runs["mle__seed0"]
    # inputs: x0, x1, x2, a. The change of x0 is driven by a, that of x1 by x0; x2 does not move
    assert np.argmax(matrix[0]) == 3 and matrix[0, 3] > 5 * max(matrix[0, 1], matrix[0, 2])
    assert np.argmax(matrix[1]) == 0 and matrix[1, 0] > 5 * max(matrix[1, 2], matrix[1, 3])
    assert matrix[2].max() < matrix[0, 3] / 5
    assert (tmp_path / "out" / "parents.png").exists() and "wrote" in out

    fits = []
    fit = parents.fit_trainer
    monkeypatch.setattr(parents, "fit_trainer", lambda *args, **kwargs: fits.append(args[3]) or fit(*args, **kwargs))
    code, _, err = run_cli(
        ["parents", str(source), "--trainers", "mle", "--seeds", "0", "1", "--output", str(output), "--resume", *FIT], capsys
    )
    assert code == 0, err
    resumed = parents.load_runs(output)
    assert fits == [1] and sorted(resumed) == ["mle__seed0", "mle__seed1"]
    np.testing.assert_array_equal(resumed["mle__seed0"], matrix)


def test_joint_sensitivity_sums_each_joints_position_and_velocity_inputs():
    env = gym.make("Humanoid-v4")
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    joints = joint_observation_indices(env, ["left_knee", "left_hip_x"])
    matrix = np.zeros((obs_dim, obs_dim + action_dim))
    knee = joints["left_knee"].qpos[0]
    matrix[knee, list(joints["left_hip_x"].all)] = [1.0, 2.0]
    matrix[knee, obs_dim:] = 0.5
    matrix[knee, obs_dim - 1] = 4.0  # an external-force entry, no joint's
    matrix[knee + 1, list(joints["left_knee"].all)] = 9.0  # another predicted variable's row: not shown
    sums = parents.joint_sensitivity(matrix, env, "left_knee")
    assert sums["left_hip_x"] == 3.0 and sums["left_knee"] == 0.0
    assert sums["actions"] == 0.5 * action_dim and sums["other"] == 4.0
    assert "root" not in sums and len(sums) == len(parents.hinge_joints(env)) + 2
    env.close()


def test_parents_command_draws_the_humanoid_knee_figure(tmp_path, capsys):
    env = gym.make("Humanoid-v4")
    buffer = ReplayBuffer(80, env.observation_space, env.action_space, device="cpu")
    rng = np.random.default_rng(0)
    for _ in range(80):
        obs = rng.normal(size=(1, 376))
        buffer.add(obs, obs + 0.01, rng.uniform(-0.4, 0.4, (1, 17)), np.zeros(1), np.zeros(1), [{}])
    source = tmp_path / "humanoid.pkl"
    save_to_pkl(source, buffer)
    args = [
        "parents",
        str(source),
        "--env",
        "Humanoid-v4",
        "--output",
        str(tmp_path / "p.npz"),
        "--updates",
        "2",
        "--hidden",
        "8",
        "--batch-size",
        "8",
        "--seeds",
        "0",
        "--test-size",
        "20",
        "--max-test-windows",
        "10",
        "--no-progress",
    ]
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    assert (tmp_path / "p_left_knee.png").exists() and (tmp_path / "p.png").exists()
    assert sorted(parents.load_runs(tmp_path / "p.npz")) == ["invariant__seed0", "mle__seed0"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--env", "Pendulum-v1"], "not a MuJoCo env"),
        (["--env", "Humanoid-v4"], "needs (376, 393)"),
        (["--trainer-kwargs", '{"nosuch": {}}'], "not among the --trainers labels"),
        (["--of", "gradient"], "invalid choice"),
    ],
)
def test_parents_bad_input_is_one_line_before_any_fit(tmp_path, capsys, monkeypatch, extra, message):
    source = tmp_path / "known.pkl"
    save_to_pkl(source, known_dynamics_buffer(200))
    monkeypatch.setattr(parents, "fit_trainer", lambda *args, **kwargs: pytest.fail("fit before the input was checked"))
    code, _, err = run_cli(["parents", str(source), "--output", str(tmp_path / "p.npz"), *FIT, *extra], capsys)
    assert code == 2 and err.count("\n") == 1 and message in err, err


def test_resuming_from_a_file_of_another_buffer_is_refused(tmp_path, capsys, monkeypatch):
    source, output = tmp_path / "known.pkl", tmp_path / "p.npz"
    save_to_pkl(source, known_dynamics_buffer(200))
    parents.save_runs(output, {"mle__seed0": np.zeros((5, 6))})
    monkeypatch.setattr(parents, "fit_trainer", lambda *args, **kwargs: pytest.fail("fit before the stored file was checked"))
    code, _, err = run_cli(["parents", str(source), "--output", str(output), "--resume", *FIT], capsys)
    assert code == 2 and "from another buffer" in err, err


def test_callback_logs_the_frozen_models_sensitivity_image_at_each_evaluation(tmp_path, tiny_kwargs):
    event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    model = SACSVG("Pendulum-v1", **tiny_kwargs(tensorboard_log=str(tmp_path)))
    callback = ModelTestErrorCallback(eval_freq=100, log_sensitivity=True)
    frozen_before_scoring = {}
    log = callback._log_test_error

    def recording_log():
        frozen_before_scoring[callback.num_timesteps] = (
            callback._frozen.models["model"],
            callback._frozen.normalizer,
            callback._held_out_windows(),
        )
        log()

    callback._log_test_error = recording_log
    model.learn(300, callback=callback, tb_log_name="run")
    (run,) = tmp_path.iterdir()
    events = event_accumulator.EventAccumulator(str(run), size_guidance={"images": 0})
    events.Reload()
    images = events.Images("model_error/model/input_sensitivity")
    assert [image.step for image in images] == [200, 300] and all(image.width > 100 for image in images)
    # the matrix drawn is the frozen copy's, on the held-out rows, not the live model's
    copy, normalizer, (starts, envs) = frozen_before_scoring[300]
    from sb3_invariant_mbrl.buffers import gather_windows

    expected = input_sensitivity(copy, gather_windows(model.replay_buffer, starts, envs, 1), normalizer, of="change")
    np.testing.assert_allclose(callback.last_sensitivity["model"], expected, rtol=1e-5)
    live = input_sensitivity(
        model.model_trainer.rollout_model,
        gather_windows(model.replay_buffer, starts, envs, 1),
        model.obs_normalizer,
        of="change",
    )
    assert not np.allclose(live, expected, rtol=1e-3)


def test_one_trainer_under_two_labels_gets_each_labels_options(tmp_path, capsys, monkeypatch):
    source, output = tmp_path / "known.pkl", tmp_path / "p.npz"
    save_to_pkl(source, known_dynamics_buffer(200))
    built = {}
    fit = parents.fit_trainer

    def recording_fit(spec, *args, **options):
        trainer, normalizer = fit(spec, *args, **options)
        built[trainer.invariance] = type(trainer).__name__
        return trainer, normalizer

    monkeypatch.setattr(parents, "fit_trainer", recording_fit)
    args = [
        "parents",
        str(source),
        "--trainers",
        "per_dim=invariant_living",
        "per_state=invariant_living",
        "--trainer-kwargs",
        '{"per_state": {"invariance": "per_state"}}',
        "--output",
        str(output),
        "--seeds",
        "0",
        *FIT[:1],
        "3",
        *FIT[2:],
    ]
    code, _, err = run_cli(args, capsys)
    assert code == 0, err
    assert built == {"per_variable": "LivingInvariantModelTrainer", "per_state": "LivingInvariantModelTrainer"}
    assert sorted(parents.load_runs(output)) == ["per_dim__seed0", "per_state__seed0"]
    code, _, err = run_cli(["parents", str(source), "--trainers", "mle", "mle", "--output", str(output), *FIT], capsys)
    assert code == 2 and "repeats a name" in err
    code, _, err = run_cli(["parents", str(source), "--trainers", "bad label=mle", "--output", str(output), *FIT], capsys)
    assert code == 2 and "Malformed trainer label" in err and err.count("\n") == 1


def test_a_run_key_gives_back_its_label_and_seed_even_when_the_label_has_underscores():
    key = parents.run_key("invariant__living_x", 12)
    assert (parents.run_label(key), parents.run_seed(key)) == ("invariant__living_x", 12)
