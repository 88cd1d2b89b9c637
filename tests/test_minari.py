"""Minari datasets in the offline commands: reading, writing with `collect --format minari`, and bad inputs."""

import csv
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_invariant_mbrl.buffers import all_window_starts, gather_windows
from sb3_invariant_mbrl.offline import ReplayBufferError, load_replay_buffer, summarize
from sb3_invariant_mbrl.offline.cli import main
from sb3_invariant_mbrl.offline.evaluate import FitConfig, evaluate_trainers
from sb3_invariant_mbrl.offline.minari_io import buffer_episodes, episodes_to_buffer, load_offline_data

minari = pytest.importorskip("minari")
from minari.data_collector.episode_buffer import EpisodeBuffer  # noqa: E402

TINY_FIT = FitConfig(updates=10, batch_size=16, hidden=16)
BUFFER_FIELDS = ("observations", "next_observations", "rewards", "dones", "timeouts")


@pytest.fixture(autouse=True)
def minari_home(tmp_path, monkeypatch) -> Path:
    """Every test keeps Minari's local storage in its own temporary folder."""
    home = tmp_path / "minari_datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(home))
    return home


def paired_rollout(env_id: str, n_steps: int, seed: int, **make_kwargs) -> tuple[ReplayBuffer, list[dict]]:
    """
    Random actions on ``env_id``, recorded twice: into an SB3 ReplayBuffer as SB3's off-policy algorithms fill it
    (a DummyVecEnv, scaled actions, the terminal observation as next observation at episode ends), and as
    Minari episodes from a plain Gymnasium loop (env actions, Gymnasium's own terminated/truncated).
    Runs past ``n_steps`` to the end of the episode in progress.
    """
    vec_env = DummyVecEnv([lambda: gym.make(env_id, **make_kwargs)])
    vec_env.seed(seed)
    env = gym.make(env_id, **make_kwargs)
    low, high = env.action_space.low, env.action_space.high
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer(n_steps + 1000, vec_env.observation_space, vec_env.action_space, device="cpu")
    vec_obs = vec_env.reset()
    obs, _ = env.reset(seed=seed)
    episodes: list[dict] = []
    episode: dict = {"observations": [obs], "actions": [], "rewards": [], "terminations": [], "truncations": []}
    for step in range(n_steps + 1000):
        scaled = rng.uniform(-1, 1, size=env.action_space.shape).astype(np.float32)
        action = low + (0.5 * (scaled + 1.0) * (high - low))  # SB3's policy.unscale_action
        new_vec_obs, reward, done, infos = vec_env.step(action[None])
        next_vec_obs = infos[0]["terminal_observation"][None] if done[0] else new_vec_obs
        buffer.add(vec_obs, next_vec_obs, scaled[None], reward, done, infos)
        vec_obs = new_vec_obs
        obs, reward, terminated, truncated, _ = env.step(action)
        for key, value in zip(
            ("observations", "actions", "rewards", "terminations", "truncations"), (obs, action, reward, terminated, truncated)
        ):
            episode[key].append(value)
        if terminated or truncated:
            episodes.append({key: np.array(value) for key, value in episode.items()})
            if step + 1 >= n_steps:
                return buffer, episodes
            obs, _ = env.reset()
            episode = {"observations": [obs], "actions": [], "rewards": [], "terminations": [], "truncations": []}
    raise AssertionError("no episode ended")


def write_dataset(dataset_id: str, episodes: list[dict], env_id: str | None = None, **kwargs) -> Path:
    buffers = [EpisodeBuffer(id=i, **episode) for i, episode in enumerate(episodes)]
    with pytest.warns(UserWarning):  # Minari asks for an author, a code link ...
        dataset = minari.create_dataset_from_buffers(dataset_id, buffers, env=env_id, **kwargs)
    return Path(dataset.storage.data_path).parent


def assert_same_buffer(read: ReplayBuffer, expected: ReplayBuffer) -> None:
    assert read.pos == expected.pos and read.n_envs == expected.n_envs == 1
    for field in BUFFER_FIELDS:
        np.testing.assert_array_equal(
            getattr(read, field)[: read.pos], getattr(expected, field)[: expected.pos], err_msg=field
        )
    # actions went through unscale (to the env's units) and scale again: equal up to float32 rounding
    np.testing.assert_allclose(read.actions[: read.pos], expected.actions[: expected.pos], atol=1e-6)


def assert_same_rows(rows: list[dict], expected: list[dict]) -> None:
    assert [{k: v for k, v in row.items() if "error" not in k} for row in rows] == [
        {k: v for k, v in row.items() if "error" not in k} for row in expected
    ]
    for field in ("error", "raw_error"):
        np.testing.assert_allclose([row[field] for row in rows], [row[field] for row in expected], rtol=1e-4)


# ---------------------------------------------------------------- reading


@pytest.mark.parametrize(
    ("env_id", "max_episode_steps", "horizon"),
    [("Pendulum-v1", 50, 3), ("InvertedPendulum-v4", 15, 2)],  # Pendulum only truncates; InvertedPendulum mostly terminates
)
def test_a_minari_dataset_reads_as_the_sb3_buffer_of_the_same_transitions(env_id, max_episode_steps, horizon):
    sb3_buffer, episodes = paired_rollout(env_id, 300, seed=3, max_episode_steps=max_episode_steps)
    path = write_dataset("test/paired-v0", episodes, env_id=gym.spec(env_id))
    terminations = sum(bool(e["terminations"][-1]) for e in episodes)
    truncations = sum(bool(e["truncations"][-1] and not e["terminations"][-1]) for e in episodes)
    assert truncations > 0 and (terminations > 0) == (env_id == "InvertedPendulum-v4")

    for source in ("test/paired-v0", path):  # a local dataset id, or the dataset's directory
        buffer = load_offline_data(source)
        assert_same_buffer(buffer, sb3_buffer)
        assert (summarize(buffer).terminations, summarize(buffer).truncations) == (terminations, truncations)

    kwargs = dict(
        trainers=["mle", "invariant"],
        sizes=[120],
        seeds=[0],
        horizons=list(range(1, horizon + 1)),
        test_size=100,
        config=TINY_FIT,
        progress=False,
    )
    assert_same_rows(evaluate_trainers(buffer, **kwargs), evaluate_trainers(sb3_buffer, **kwargs))


def test_terminations_and_truncations_map_onto_sb3s_dones_and_timeouts():
    flags = [(True, False), (False, True), (True, True), (False, False)]  # each episode's last step
    episodes = []
    for k, (terminated, truncated) in enumerate(flags):
        steps = 3
        episodes.append(
            {
                "observations": np.arange(steps + 1, dtype=np.float32)[:, None] + 10 * k,
                "actions": np.zeros((steps, 1), dtype=np.float32),
                "rewards": np.zeros(steps),
                "terminations": np.array([False] * (steps - 1) + [terminated]),
                "truncations": np.array([False] * (steps - 1) + [truncated]),
            }
        )
    buffer = episodes_to_buffer(episodes, spaces.Box(-np.inf, np.inf, (1,)), spaces.Box(-1, 1, (1,)))
    assert buffer.dones[:12, 0].tolist() == [0, 0, 1] * 4
    # SB3's VecEnv: TimeLimit.truncated = truncated and not terminated; an end flagged neither is a truncation
    assert buffer.timeouts[2::3, 0][:4].tolist() == [0, 1, 0, 1]
    starts, envs = all_window_starts(buffer, 3)
    assert starts.tolist() == [0, 3, 6, 9]  # one window per episode, none across two
    windows = gather_windows(buffer, starts, envs, 3)
    assert windows.terminated[-1].tolist() == [1.0, 0.0, 1.0, 0.0]
    assert windows.observations[-1, :, 0].tolist() == [3, 13, 23, 33]  # each episode's own last observation


# ---------------------------------------------------------------- writing


def _ring_buffer() -> ReplayBuffer:
    """2 envs, capacity 6 rows, 9 steps written: rows hold steps 3..8. Env 0 terminates at step 4, env 1 is truncated at 5."""
    buffer = ReplayBuffer(12, spaces.Box(-np.inf, np.inf, (2,)), spaces.Box(-2, 2, (1,)), device="cpu", n_envs=2)
    for step in range(9):
        obs = np.array([[step, 0], [step, 1]], dtype=np.float32)
        done = np.array([step == 4, step == 5])
        infos = [{"TimeLimit.truncated": False}, {"TimeLimit.truncated": step == 5}]
        buffer.add(obs, obs + [0.5, 0], np.full((2, 1), step / 10), np.array([step, -step]), done, infos)
    return buffer


def test_an_sb3_buffer_is_cut_into_minari_episodes_in_time_order():
    episodes = buffer_episodes(_ring_buffer(), spaces.Box(-2, 2, (1,)))
    # (env, steps): env 0 3..4 (terminated), env 1 3..5 (truncated), env 0 5..8, env 1 6..8 (both unfinished)
    firsts = [(int(e["observations"][0, 1]), int(e["observations"][0, 0])) for e in episodes]
    assert firsts == [(0, 3), (1, 3), (0, 5), (1, 6)]
    assert [len(e["rewards"]) for e in episodes] == [2, 3, 4, 3]
    assert [e["terminations"].tolist() for e in episodes][:2] == [[False, True], [False, False, False]]
    assert [e["truncations"][-1] for e in episodes] == [False, True, True, True]  # unfinished ends: truncated
    assert episodes[0]["observations"][:, 0].tolist() == [3, 4, 4.5]  # last: the stored terminal next observation
    np.testing.assert_allclose(episodes[0]["actions"][:, 0], [0.6, 0.8], rtol=1e-6)  # [-1, 1] -> [-2, 2]
    assert episodes[1]["rewards"].tolist() == [-3, -4, -5]


def test_collect_format_minari_writes_a_dataset_that_evaluates_like_the_sb3_buffer(tmp_path, minari_home, capsys):
    collect = ["collect", "--env", "Pendulum-v1", "--steps", "450", "--learning-starts", "450", "--seed", "1", "--no-progress"]
    assert main([*collect, "--output", str(tmp_path / "pendulum.pkl")]) == 0
    assert main([*collect, "--format", "minari", "--output", "sb3/pendulum/random-v0"]) == 0
    assert f"wrote {minari_home / 'sb3/pendulum/random-v0'}" in capsys.readouterr().out

    dataset = minari.load_dataset("sb3/pendulum/random-v0")
    assert (dataset.total_episodes, dataset.total_steps, dataset.env_spec.id) == (3, 450, "Pendulum-v1")
    last = list(dataset.iterate_episodes())[-1]
    assert len(last) == 50 and last.truncations[-1] and not last.terminations.any()  # cut by the end of collection
    sb3_buffer = load_replay_buffer(tmp_path / "pendulum.pkl")
    env_actions = np.concatenate([episode.actions for episode in dataset.iterate_episodes()])
    np.testing.assert_allclose(env_actions, 2 * sb3_buffer.actions[:, 0], rtol=1e-6)  # Pendulum's torque in [-2, 2]
    assert np.abs(env_actions).max() > 1.5

    outputs = {}
    for name, source in (("sb3", str(tmp_path / "pendulum.pkl")), ("minari", "sb3/pendulum/random-v0")):
        outputs[name] = tmp_path / f"{name}.csv"
        argv = [
            "evaluate",
            source,
            "--sizes",
            "150",
            "300",
            "--test-size",
            "100",
            "--horizons",
            "1",
            "3",
            "--seeds",
            "0",
            "--updates",
            "10",
            "--hidden",
            "16",
            "--batch-size",
            "16",
            "--no-progress",
            "--output",
            str(outputs[name]),
        ]
        assert main(argv) == 0
    rows = {name: list(csv.DictReader(path.open())) for name, path in outputs.items()}
    assert len(rows["sb3"]) == 2 * 2 * 2
    as_numbers = {
        name: [{k: (float(v) if "error" in k else v) for k, v in row.items()} for row in table] for name, table in rows.items()
    }
    assert_same_rows(as_numbers["minari"], as_numbers["sb3"])


# ---------------------------------------------------------------- bad inputs


def _fails_with(argv: list[str], capsys, *messages: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err  # one line, no traceback
    for message in messages:
        assert message in err, err


def _evaluate(source: str) -> list[str]:
    return ["evaluate", str(source), "--sizes", "10", "--no-progress"]


def test_a_dataset_not_in_local_storage_says_how_to_download_it(capsys):
    _fails_with(
        _evaluate("mujoco/pendulum/expert-v0"), capsys, "not in local storage", "`minari download mujoco/pendulum/expert-v0`"
    )


@pytest.mark.parametrize(
    ("observation_space", "message"),
    [
        (spaces.Dict({"position": spaces.Box(-1, 1, (2,)), "goal": spaces.Box(-1, 1, (2,))}), "Dict observations"),
        (spaces.Box(0, 255, (32, 32, 3), dtype=np.uint8), "image observations of shape (32, 32, 3)"),
    ],
)
def test_a_dataset_the_world_model_cannot_use_gets_a_one_line_error(observation_space, message, capsys):
    observations = [observation_space.sample() for _ in range(3)]
    stacked = (
        {key: np.stack([o[key] for o in observations]) for key in observation_space}
        if isinstance(observation_space, spaces.Dict)
        else np.stack(observations)
    )
    episode = {
        "observations": stacked,
        "actions": np.zeros((2, 1), dtype=np.float32),
        "rewards": np.zeros(2),
        "terminations": np.array([False, True]),
        "truncations": np.array([False, False]),
    }
    action_space = spaces.Box(-1, 1, (1,))
    write_dataset(
        "test/bad-v0", [episode], observation_space=observation_space, action_space=action_space, jpeg_encoding=False
    )
    _fails_with(_evaluate("test/bad-v0"), capsys, message)


def test_sources_that_are_neither_a_buffer_nor_a_dataset_get_a_one_line_error(tmp_path, capsys):
    (tmp_path / "folder").mkdir()
    _fails_with(_evaluate(tmp_path / "folder"), capsys, "not a Minari dataset")
    _fails_with(_evaluate(tmp_path / "nothing_here"), capsys, "No replay buffer or Minari dataset at")


def test_collect_checks_the_dataset_id_before_training(monkeypatch, capsys):
    def no_training(*args, **kwargs):
        raise AssertionError("collect trained before checking its output")

    monkeypatch.setattr("sb3_invariant_mbrl.offline.collect.make_vec_env", no_training)
    collect = ["collect", "--env", "Pendulum-v1", "--steps", "1000", "--format", "minari", "--output"]
    _fails_with([*collect, "not an id"], capsys, "is not a Minari dataset id")
    write_dataset("test/taken-v0", [], observation_space=spaces.Box(-1, 1, (3,)), action_space=spaces.Box(-2, 2, (1,)))
    _fails_with([*collect, "test/taken-v0"], capsys, "exists already")


def test_without_minari_the_minari_options_say_how_to_install_it(tmp_path, monkeypatch, capsys):
    buffer, _ = paired_rollout("Pendulum-v1", 20, seed=0, max_episode_steps=10)
    from stable_baselines3.common.save_util import save_to_pkl

    save_to_pkl(tmp_path / "buffer.pkl", buffer)
    monkeypatch.setitem(sys.modules, "minari", None)  # `import minari` now raises ImportError
    hint = "pip install -e '.[minari]'"
    _fails_with(_evaluate("mujoco/pendulum/expert-v0"), capsys, hint)
    _fails_with(
        ["collect", "--env", "Pendulum-v1", "--steps", "100", "--format", "minari", "--output", "sb3/p-v0"], capsys, hint
    )
    assert load_offline_data(tmp_path / "buffer.pkl").pos == buffer.pos  # SB3 buffers need no minari
    with pytest.raises(ReplayBufferError, match="minari"):
        load_offline_data(tmp_path)  # a directory is read as a Minari dataset
