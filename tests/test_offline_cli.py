"""The offline CLI's bad inputs: each ends in a one-line error and a non-zero exit, never in a traceback."""

import subprocess
import sys

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.save_util import save_to_pkl
from torch import nn

from sb3_invariant_mbrl.buffers import sample_windows
from sb3_invariant_mbrl.offline.cli import main
from sb3_invariant_mbrl.offline.errors import OfflineInputError
from sb3_invariant_mbrl.offline.evaluate import FitConfig, evaluate_trainers, fresh_world_model
from sb3_invariant_mbrl.trainers.mle import MLEModelTrainer

ACTION_SPACE = spaces.Box(-1, 1, shape=(1,), dtype=np.float32)


def episode_buffer(episode_ends: set[int], n_steps: int, n_envs: int = 1, obs_dim: int = 2, seed: int = 0) -> ReplayBuffer:
    """Random observations; every env's episode ends (termination) after each step in ``episode_ends``."""
    rng = np.random.default_rng(seed)
    space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
    buffer = ReplayBuffer(n_steps * n_envs, space, ACTION_SPACE, device="cpu", n_envs=n_envs)
    for step in range(n_steps):
        obs = rng.normal(size=(n_envs, obs_dim)).astype(np.float32)
        done = np.full(n_envs, step in episode_ends)
        buffer.add(obs, obs + 0.1, rng.uniform(-1, 1, (n_envs, 1)), np.zeros(n_envs), done, [{} for _ in range(n_envs)])
    return buffer


@pytest.fixture
def buffer_file(tmp_path):
    """200 steps of one env in episodes of 20 steps: every default option works on it."""
    path = tmp_path / "buffer.pkl"
    save_to_pkl(path, episode_buffer(set(range(19, 200, 20)), 200))
    return path


def fit_options(tmp_path) -> list[str]:
    return [
        "--updates",
        "2",
        "--hidden",
        "8",
        "--batch-size",
        "4",
        "--seeds",
        "0",
        "--no-progress",
        "--output",
        str(tmp_path / "out.csv"),
    ]


def run(argv: list[str], capsys) -> tuple[int, str]:
    """Exit status and stderr of ``main(argv)``; an exception other than SystemExit fails the test (a traceback)."""
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    return code, capsys.readouterr().err


def assert_one_line_error(code: int, err: str, message: str) -> None:
    assert code == 2, err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert "error:" in err and message in err, err


@pytest.mark.parametrize(
    ("trainer", "message"),
    [
        ("nosuch", "Unknown trainer 'nosuch'"),
        ("mle:", "Malformed trainer 'mle:'"),
        (":MLEModelTrainer", "Malformed trainer"),
        ("sb3_invariant_mbrl.trainers:MLE Trainer", "Malformed trainer"),
        ("no_such_module_xyz:Trainer", "Cannot import trainer"),
        ("sb3_invariant_mbrl.trainers:NoSuchTrainer", "Cannot import trainer"),
        (".relative:Trainer", "Cannot import trainer"),
        ("sb3_invariant_mbrl.trainers:make_trainer", "is not a ModelTrainer subclass"),
    ],
)
def test_unknown_or_malformed_trainers(tmp_path, buffer_file, capsys, trainer, message):
    argv = [
        "evaluate",
        str(buffer_file),
        "--trainers",
        "mle",
        trainer,
        "--sizes",
        "100",
        "--test-size",
        "50",
        *fit_options(tmp_path),
    ]
    assert_one_line_error(*run(argv, capsys), message)


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--seeds", "-1", "expected an integer >= 0, got -1"),
        ("--seeds", "one", "expected an integer, got 'one'"),
        ("--lr", "-0.001", "expected a finite number > 0"),
        ("--lr", "nan", "expected a finite number > 0"),
        ("--lr", "0", "expected a finite number > 0"),
        ("--device", "gpu7", "not a torch device: 'gpu7'"),
    ],
)
def test_bad_fit_options(tmp_path, buffer_file, capsys, option, value, message):
    argv = ["evaluate", str(buffer_file), "--sizes", "100", "--test-size", "50", *fit_options(tmp_path), option, value]
    code, err = run(argv, capsys)
    assert_one_line_error(code, err, message)
    assert f"argument {option}" in err
    assert not (tmp_path / "out.csv").exists()


def test_cuda_device_without_cuda(tmp_path, buffer_file, capsys, monkeypatch):
    monkeypatch.setattr(th.cuda, "is_available", lambda: False)
    for command in (
        ["evaluate", str(buffer_file), "--sizes", "100", *fit_options(tmp_path)],
        ["collect", "--env", "Pendulum-v1", "--steps", "10", "--output", "x"],
    ):
        assert_one_line_error(*run([*command, "--device", "cuda"], capsys), "CUDA is not available here")


def test_training_rows_without_a_valid_window(tmp_path, capsys):
    # Two envs whose episodes last one step in the 40 oldest rows (the training rows), 20 steps afterwards.
    ends = set(range(40)) | set(range(59, 200, 20))
    path = tmp_path / "short.pkl"
    save_to_pkl(path, episode_buffer(ends, 200, n_envs=2))
    argv = ["evaluate", str(path), "--sizes", "80", "--test-size", "100", "--horizons", "3", *fit_options(tmp_path)]
    assert_one_line_error(
        *run(argv, capsys), "The training rows 0:40 (80 transitions over 2 envs) hold no window of 3 transitions"
    )
    # The same buffer trains where its episodes are long enough (1-step windows fit anywhere).
    assert run([*argv[: -len(fit_options(tmp_path))], "--horizons", "1", *fit_options(tmp_path)], capsys)[0] == 0


def test_training_rows_with_few_valid_windows_are_sampled_from_the_valid_ones():
    # 3000 steps in 1-step episodes except one 10-step episode (rows 100..109): 8 of 2998 windows of 3 are valid.
    buffer = episode_buffer(set(range(3000)) - set(range(100, 109)), 3000)
    # training's sampler completes a short rejection round from the enumerated valid windows (no retry loop)
    drawn = sample_windows(buffer, 64, 3, time_range=(0, 3000), rng=np.random.default_rng(0)).observations[0, :, 0].numpy()
    assert np.isin(drawn, buffer.observations[100:108, 0, 0]).all() and len(set(drawn)) > 1
    world_model = fresh_world_model("mle", buffer, (0, 3000), 0, FitConfig(hidden=8), 3)
    windows = world_model.sample(64)
    first = world_model.denormalize(windows.observations[0]).numpy()
    starts = [int(np.flatnonzero(np.all(np.isclose(buffer.observations[:, 0], row, atol=1e-5), axis=1))[0]) for row in first]
    assert set(starts) <= set(range(100, 108)) and len(set(starts)) > 1


def test_mask_with_an_unknown_target_joint_or_env(tmp_path, capsys):
    humanoid = tmp_path / "humanoid.pkl"
    save_to_pkl(humanoid, episode_buffer(set(), 60, obs_dim=376))
    options = ["--test-size", "20", "--horizons", "3", *fit_options(tmp_path)]
    code, err = run(["mask", str(humanoid), "--env", "Humanoid-v4", "--target-joint", "nosuch", *options], capsys)
    assert_one_line_error(code, err, "The MuJoCo model has no joint 'nosuch'")
    assert_one_line_error(*run(["mask", str(humanoid), "--env", "NoSuch-v0", *options], capsys), "NoSuch")
    pendulum = tmp_path / "pendulum.pkl"
    save_to_pkl(pendulum, episode_buffer(set(), 60, obs_dim=3))
    assert_one_line_error(
        *run(["mask", str(pendulum), "--env", "Pendulum-v1", *options], capsys), "Pendulum-v1 is not a MuJoCo env"
    )


def test_collect_with_an_unknown_env(tmp_path, capsys):
    assert_one_line_error(
        *run(["collect", "--env", "NoSuch-v0", "--steps", "10", "--output", str(tmp_path / "b")], capsys), "NoSuch"
    )


def test_an_unwritable_output_is_reported_before_the_buffer_is_read(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    argv = ["evaluate", str(tmp_path / "missing.pkl"), "--sizes", "10", *fit_options(tmp_path)[:-1], str(blocker / "out.csv")]
    code, err = run(argv, capsys)
    assert_one_line_error(code, err, f"Cannot write the output {blocker / 'out.csv'}")


class _Wrapped(nn.Module):
    """A model that is not a RecurrentDynamics but rolls out like one."""

    def __init__(self, inner: nn.Module) -> None:
        super().__init__()
        self.inner = inner

    def rollout(self, *args, **kwargs):
        return self.inner.rollout(*args, **kwargs)


class NonRecurrentTrainer(MLEModelTrainer):
    """A user trainer whose model is wrapped, so ``dynamics_models()`` finds none; counts its update calls."""

    calls = 0

    def _build(self) -> None:
        super()._build()
        self.wrapped = _Wrapped(self.model)

    @property
    def rollout_model(self):
        return self.wrapped

    def components(self):
        return {"wrapped": self.wrapped, "optimizer": self.optimizer}

    def update(self, sample):
        NonRecurrentTrainer.calls += 1
        return super().update(sample)


def test_updates_per_model_with_a_trainer_whose_models_are_not_recurrent_dynamics(tmp_path, buffer_file, capsys):
    name = f"{__name__}:NonRecurrentTrainer"
    argv = ["evaluate", str(buffer_file), "--trainers", name, "--sizes", "100", "--test-size", "50", *fit_options(tmp_path)]
    NonRecurrentTrainer.calls = 0
    assert_one_line_error(*run([*argv, "--updates-per-model"], capsys), "NonRecurrentTrainer.dynamics_models() returns none")
    assert NonRecurrentTrainer.calls == 0  # refused before any fit
    # Without the flag it gets its updates: 7 per fit, for each of two seeds.
    from sb3_invariant_mbrl.offline.replay import load_replay_buffer

    config = FitConfig(updates=7, batch_size=4, hidden=8)
    rows = evaluate_trainers(
        load_replay_buffer(buffer_file),
        [name],
        [100],
        seeds=[0, 1],
        horizons=[1, 2],
        test_size=50,
        config=config,
        progress=False,
    )
    assert NonRecurrentTrainer.calls == 14 and len(rows) == 4
    with pytest.raises(OfflineInputError, match="returns none"):
        evaluate_trainers(
            load_replay_buffer(buffer_file),
            [name],
            [100],
            test_size=50,
            config=FitConfig(updates=1, updates_per_model=True),
            progress=False,
        )


def test_the_module_entry_point_prints_one_line_and_no_traceback(tmp_path):
    command = [sys.executable, "-m", "sb3_invariant_mbrl.offline", "evaluate", str(tmp_path / "missing.pkl"), "--sizes", "10"]
    result = subprocess.run([*command, "--output", str(tmp_path / "e.csv")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.startswith("error: No replay buffer") and result.stderr.count("\n") == 1


def test_evaluate_takes_trainer_kwargs_keyed_by_label(buffer_file, tmp_path, capsys):
    """``evaluate --trainer-kwargs`` reaches each label's trainer: two causal rules side by side (issue 42)."""
    options = '{"dense": {"discovery": "dense"}, "oracle": {"discovery": "oracle", "mask": [[1, 0, 0], [0, 1, 1]]}}'
    argv = ["evaluate", str(buffer_file), "--sizes", "100", "--test-size", "50", "--horizons", "1"]
    argv += ["--trainers", "dense=causal", "oracle=causal", "--trainer-kwargs", options, *fit_options(tmp_path)]
    code, err = run(argv, capsys)
    assert code == 0, err
    rows = (tmp_path / "out.csv").read_text().splitlines()
    assert [row.split(",")[0] for row in rows[1:]] == ["dense", "oracle"]
    assert rows[1].split(",")[4] != rows[2].split(",")[4]  # the masks differ, so do the errors


@pytest.mark.parametrize(
    ("command", "trainer_kwargs", "message"),
    [
        ("evaluate", '{"causal": {"discovery": "oracle", "mask": [[1.5, 0, 0], [0, 1, 0]]}}', "mask must hold True/False"),
        ("evaluate", '{"causal": {"variable_hidden": [-4]}}', "variable_hidden must be a list of layer widths"),
        ("evaluate", '{"causal": {"reference_mask": "NoSuchEnv-v0"}}', "is not a registered env id"),
        ("evaluate", '{"other": {}}', "--trainer-kwargs names ['other'], which are not among the --trainers labels"),
        ("parents", '{"causal": {"discovery_kwargs": {"score_windows": 0}}}', "score_windows must be an integer >= 2, got 0"),
        ("parents", '{"causal": {"variable_hidden": "64"}}', "variable_hidden must be a list of layer widths"),
        ("parents", '{"causal": {"warmup_updates": 2.5}}', "warmup_updates must be an integer >= 1"),
    ],
)
def test_bad_causal_trainer_kwargs_are_one_line_errors_before_any_fit(
    buffer_file, tmp_path, capsys, command, trainer_kwargs, message
):
    argv = [command, str(buffer_file), "--test-size", "50", "--trainers", "causal", "--trainer-kwargs", trainer_kwargs]
    argv += ["--sizes", "100"] if command == "evaluate" else ["--output", str(tmp_path / "parents.npz")]
    code, err = run([*argv, *fit_options(tmp_path)[:-2]], capsys)
    assert_one_line_error(code, err, message)
