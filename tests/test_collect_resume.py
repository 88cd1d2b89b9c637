"""offline collect resumes a killed collection from its newest checkpoint, and checkpoints change nothing else."""

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from stable_baselines3.common.save_util import load_from_pkl

from sb3_invariant_mbrl.offline.cli import main
from sb3_invariant_mbrl.offline.collect import collect_buffer

ROOT = Path(__file__).resolve().parents[1]
TINY = {"policy_kwargs": {"net_arch": [16]}, "batch_size": 32}


def command(output: Path, *extra: str) -> list[str]:
    return [
        *("collect", "--env", "Pendulum-v1", "--steps", "1000", "--learning-starts", "100", "--seed", "3"),
        *("--algo-kwargs", json.dumps(TINY), "--output", str(output), "--no-progress", "--threads", "1", *extra),
    ]


def stored(path: Path) -> dict[str, np.ndarray]:
    buffer = load_from_pkl(path)
    rows = buffer.buffer_size if buffer.full else buffer.pos
    return {name: getattr(buffer, name)[:rows, 0].copy() for name in ("observations", "actions", "dones", "timeouts")}


def test_checkpoints_change_nothing_and_leave_nothing_behind(tmp_path):
    plain = collect_buffer(
        "Pendulum-v1",
        600,
        tmp_path / "plain",
        seed=1,
        learning_starts=100,
        algo_kwargs=TINY,
        progress=False,
        checkpoint_every=None,
    )
    checked = collect_buffer(
        "Pendulum-v1",
        600,
        tmp_path / "checked",
        seed=1,
        learning_starts=100,
        algo_kwargs=TINY,
        progress=False,
        checkpoint_every=150,
    )
    for name, values in stored(plain).items():
        np.testing.assert_array_equal(stored(checked)[name], values, err_msg=name)
    assert not (tmp_path / "checked.pkl.partial").exists()


def test_a_killed_collection_resumes_from_its_newest_checkpoint(tmp_path):
    output = tmp_path / "buffer.pkl"
    argv = command(output, "--checkpoint-every", "250")
    process = subprocess.Popen([sys.executable, "-m", "sb3_invariant_mbrl.offline", *argv], cwd=ROOT)
    checkpoint = tmp_path / "buffer.pkl.partial" / "step_000000500"
    deadline = time.monotonic() + 120
    while not (checkpoint / "settings.json").exists():
        assert process.poll() is None and time.monotonic() < deadline, "no checkpoint at 500 steps"
        time.sleep(0.05)
    process.kill()  # kill -9: nothing is flushed or cleaned up
    process.wait()
    assert not output.exists()
    before = stored(checkpoint / "buffer.pkl")
    assert len(before["dones"]) == 500
    kept = tmp_path / "kept.pkl"
    shutil.copy(checkpoint / "buffer.pkl", kept)  # the resumed run deletes its checkpoints when it is done
    assert main(argv) in (0, None)
    after = stored(output)
    assert len(after["dones"]) == 1000 and not (tmp_path / "buffer.pkl.partial").exists()
    for name in ("observations", "actions"):
        np.testing.assert_array_equal(after[name][:500], before[name], err_msg=name)
    # Pendulum's episodes end at 200, 400, ...: the 500th transition did not end one, so the resume ended it as a
    # truncation (no window spans the break), and the collection went on from a reset
    assert before["dones"][499] == 0 and after["dones"][499] == 1 and after["timeouts"][499] == 1
    assert after["dones"][:499].sum() == before["dones"][:499].sum() == 2


def test_a_partial_collection_with_other_settings_is_refused_in_one_line(tmp_path, capsys):
    folder = tmp_path / "buffer.pkl.partial" / "step_000000250"
    folder.mkdir(parents=True)
    (folder / "settings.json").write_text(json.dumps(dict(env="Pendulum-v1", steps=1000, seed=4)))
    try:
        code = main(command(tmp_path / "buffer.pkl"))
    except SystemExit as exit_:
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "holds a partial collection made with other" in err and "seed" in err and "delete that folder" in err
