"""
Benchmark runs that survive a kill (issue 39): a run killed with SIGKILL at a random step, or in the middle of
writing a checkpoint, resumes from its last checkpoint when the same command runs again, and its record is the
record of a run that was never killed.
"""

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from benchmarks.agents import tiny_sac_svg_kwargs
from benchmarks.run_state import RunCheckpoint, env_state, restore_env_state

REPO = Path(__file__).resolve().parents[1]
CHECKPOINTS = [150, 300, 450]

#: The child: one tiny SACSVG run on Hopper-v4 (a MuJoCo env whose episodes terminate) through the benchmarks' job
#: loop. ``KILL_AT`` (a step) makes it SIGKILL itself in the first train() call at or after that step;
#: ``KILL_IN_SAVE`` in the middle of writing the checkpoint of that step. Both are patches of this script alone.
CHILD = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    sys.path.insert(0, {repo!r})
    from benchmarks import agents, run_state
    from benchmarks.agents import AGENTS, Agent, run_one
    from benchmarks.jobs import run_jobs

    kwargs = {kwargs!r}
    AGENTS["tiny-test"] = Agent("SACSVG", kwargs)
    record, folder = Path(sys.argv[1]), Path(sys.argv[2])
    kill_at, kill_in_save = int(os.environ.get("KILL_AT", "0")), int(os.environ.get("KILL_IN_SAVE", "0"))
    if kill_at:
        from sb3_invariant_mbrl import SACSVG
        train = SACSVG.train
        def killing_train(self, *args, **kw):
            if self.num_timesteps >= kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            return train(self, *args, **kw)
        SACSVG.train = killing_train
    if kill_in_save:
        dump = run_state.pickle.dump
        def killing_dump(state, file, **kw):
            dump(state, file, **kw)
            if isinstance(state, dict) and state.get("progress", dict()).get("done") == kill_in_save:
                file.flush()
                os.kill(os.getpid(), signal.SIGKILL)
        run_state.pickle.dump = killing_dump

    def job(checkpoint=None):
        return run_one("tiny-test", "Hopper-v4", 3, {checkpoints!r}, 2, checkpoint=checkpoint)

    run_jobs([(record, (job,))], "test", lambda: "", checkpoints=folder)
    """
)


def run_child(tmp_path: Path, name: str, **environment: int) -> subprocess.CompletedProcess:
    kwargs = tiny_sac_svg_kwargs()
    for key in ("seed", "device"):
        kwargs.pop(key)
    script = tmp_path / "child.py"
    script.write_text(CHILD.format(repo=str(REPO), kwargs=kwargs, checkpoints=CHECKPOINTS))
    env = {**os.environ, "OMP_NUM_THREADS": "1", **{key: str(value) for key, value in environment.items()}}
    return subprocess.run(
        [sys.executable, str(script), str(tmp_path / f"{name}.json"), str(tmp_path / "checkpoints")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def unkilled(tmp_path_factory) -> dict:
    tmp_path = tmp_path_factory.mktemp("unkilled")
    done = run_child(tmp_path, "run")
    assert done.returncode == 0, done.stderr
    return json.loads((tmp_path / "run.json").read_text())


@pytest.mark.parametrize("how", ["train", "save"])
def test_a_killed_run_resumes_and_gives_the_unkilled_record(tmp_path, unkilled, how):
    rng = random.Random(f"kill-{how}")
    if how == "train":  # a random step after the first checkpoint: the run has one to resume from
        kill = dict(KILL_AT=rng.randint(CHECKPOINTS[0] + 1, CHECKPOINTS[-1] - 1))
        resumed_from = [max(step for step in CHECKPOINTS if step < kill["KILL_AT"])]
    else:  # while the second checkpoint is being written: the first one must stay whole and be used
        kill = dict(KILL_IN_SAVE=CHECKPOINTS[1])
        resumed_from = [CHECKPOINTS[0]]
    killed = run_child(tmp_path, "run", **kill)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert not (tmp_path / "run.json").exists()
    assert list((tmp_path / "checkpoints").rglob("state.pkl")), "the killed run left no checkpoint"

    resumed = run_child(tmp_path, "run")
    assert resumed.returncode == 0, resumed.stderr
    record = json.loads((tmp_path / "run.json").read_text())
    assert record["resumed_from"] == resumed_from, "the second process did not resume from the last checkpoint"
    # the evaluations before the kill, and after it: the numbers of the run that was never killed
    assert record["episode_returns"] == unkilled["episode_returns"]
    assert record["returns"] == unkilled["returns"]
    assert unkilled["resumed_from"] == []
    assert not list((tmp_path / "checkpoints").rglob("state.pkl")), "the checkpoint outlived the record"
    assert "killed" not in record


def test_the_record_describes_itself(unkilled):
    assert unkilled["protocol"]["eval_episodes"] == 2 and unkilled["protocol"]["deterministic"] is True
    assert unkilled["protocol"]["eval_env_seed"] == 10_003
    assert unkilled["arguments"]["batch_size"] == 32 and unkilled["arguments"]["model_trainer"] == "mle"
    assert unkilled["arguments"]["expansion_trust"] == "in_range"  # the preset's, resolved: not given by the agent
    stamp = unkilled["machine"]
    assert stamp["library_set"].startswith("set-") and stamp["versions"]["mujoco"]
    assert stamp["date"][:4].isdigit() and stamp["commit"]
    later = [value for step, value in zip(CHECKPOINTS, unkilled["returns"]) if step > 0.4 * CHECKPOINTS[-1]]
    assert unkilled["auc"] == pytest.approx(np.mean(later))
    assert len(later) == 2


def test_env_state_brings_back_the_episode_in_progress():
    env = gym.make("Hopper-v4")
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(5):
        env.step(env.action_space.sample())
    saved = env_state(env)
    other = gym.make("Hopper-v4")
    other.reset(seed=123)
    restore_env_state(other, saved)
    actions = [env.action_space.sample() for _ in range(30)]
    for action in actions:
        first, second = env.step(action), other.step(action)
        np.testing.assert_array_equal(first[0], second[0])
        assert first[1:4] == second[1:4]
    with pytest.raises(ValueError, match="not the same env"):
        restore_env_state(gym.make("Hopper-v4").unwrapped, saved)


def test_a_damaged_checkpoint_is_not_resumed(tmp_path):
    folder = tmp_path / "run"
    (folder / "step_000000150").mkdir(parents=True)
    (folder / "step_000000150" / "state.pkl").write_bytes(b"not a pickle")
    with pytest.warns(UserWarning, match="does not load"):
        assert RunCheckpoint(folder).load(lambda: None, None) is None


@pytest.mark.parametrize("algorithm", ["SAC", "InvariantSACSVG"])
def test_the_evidence_agents_resume_exactly_from_a_leftover_checkpoint(tmp_path, monkeypatch, algorithm):
    """SB3's SAC and the invariant trainer (two models, a critic) carry all their state through a checkpoint too."""
    from benchmarks import agents

    if algorithm == "SAC":
        kwargs = dict(policy_kwargs=dict(net_arch=[32, 32]), learning_starts=100, batch_size=32, buffer_size=2000)
    else:
        kwargs = tiny_sac_svg_kwargs(model_trainer_kwargs=dict(critic_hidden=(16,), critic_output_dim=8))
        for key in ("seed", "device"):
            kwargs.pop(key)
    monkeypatch.setitem(agents.AGENTS, "tiny-test", agents.Agent(algorithm, kwargs))
    unkilled = agents.run_one("tiny-test", "Hopper-v4", 1, CHECKPOINTS, 2)
    checkpoint = RunCheckpoint(tmp_path / "run")
    agents.run_one("tiny-test", "Hopper-v4", 1, CHECKPOINTS[:2], 2, checkpoint=checkpoint)  # leaves its 150 checkpoint
    resumed = agents.run_one("tiny-test", "Hopper-v4", 1, CHECKPOINTS, 2, checkpoint=checkpoint)
    assert resumed["resumed_from"] == [CHECKPOINTS[0]]
    assert resumed["episode_returns"] == unkilled["episode_returns"]
