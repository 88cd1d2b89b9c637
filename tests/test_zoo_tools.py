"""The zoo CLI beyond train/enjoy: nested hyperparameter merging, --trial-id, record-video and rl-zoo3's plots."""

import argparse
import os
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import optuna
import pytest

from sb3_invariant_mbrl import SACSVG
from sb3_invariant_mbrl.zoo import default_conf_file, headless, register
from sb3_invariant_mbrl.zoo.__main__ import main
from sb3_invariant_mbrl.zoo.hyperparams_opt import SAMPLERS
from sb3_invariant_mbrl.zoo.nested import merge_nested, merging_nested_hyperparameters

ALGO = "invariant_sac_svg"
# the Pendulum-v1 entry of zoo_hyperparams/invariant_sac_svg.yml
YML_TRAINER_KWARGS = {"invariance_weight": 1.0, "critic_hidden": [64], "critic_output_dim": 32}
TRIAL_PARAMS = {
    "horizon": 4,
    "learning_rate": 3e-4,
    "model_learning_rate": 1e-3,
    "batch_size_pow": 7,
    "model_batch_size_pow": 6,
    "model_gradient_steps": 2,
    "tau": 0.005,
    "one_minus_gamma": 0.01,
    "expansion_trust": "disagreement",
    "invariance_weight": 2.0,
}


def test_merge_nested_keeps_what_the_override_does_not_set():
    base = {
        "model_trainer_kwargs": {"invariance_weight": 1.0, "critic_hidden": [64], "inner": {"a": 1, "b": 2}},
        "dynamics_kwargs": {"latent_dim": 64},
    }
    override = {
        "model_trainer_kwargs": {"invariance_weight": 0.5, "inner": {"b": 3}},
        "learning_rate": 1e-3,
        "policy_kwargs": {"net_arch": [8]},
    }
    assert merge_nested(base, override) == {
        "model_trainer_kwargs": {"invariance_weight": 0.5, "critic_hidden": [64], "inner": {"a": 1, "b": 3}},
        "learning_rate": 1e-3,
        "policy_kwargs": {"net_arch": [8]},  # not a nested key: replaced as rl-zoo3 does
    }
    assert merge_nested(base, {"dynamics_kwargs": None}) == {"dynamics_kwargs": None}  # a non-dict replaces


def manager(tmp_path, **kwargs):
    from rl_zoo3.exp_manager import ExperimentManager

    register()
    options = dict(n_timesteps=1, eval_freq=-1, verbose=0, config=str(default_conf_file(ALGO)), seed=0, device="cpu")
    return ExperimentManager(argparse.Namespace(), ALGO, "Pendulum-v1", str(tmp_path), **{**options, **kwargs})


def test_a_nested_params_override_is_merged_into_the_yml_dict(tmp_path):
    override = {"model_trainer_kwargs": {"invariance_weight": 0.5}, "dynamics_kwargs": {"gru_layers": 2}}
    replaced, _ = manager(tmp_path, hyperparams=override).read_hyperparameters()
    assert replaced["model_trainer_kwargs"] == {"invariance_weight": 0.5}  # rl-zoo3 alone drops critic_hidden ...
    with merging_nested_hyperparameters((ALGO,)):
        merged, saved = manager(tmp_path, hyperparams=override).read_hyperparameters()
    assert merged["model_trainer_kwargs"] == {**YML_TRAINER_KWARGS, "invariance_weight": 0.5}
    assert merged["dynamics_kwargs"] == {"encoder_hidden": [64], "latent_dim": 64, "gru_hidden": 64, "gru_layers": 2}
    assert saved["model_trainer_kwargs"] == merged["model_trainer_kwargs"]  # what config.yml records
    assert merged["learning_starts"] == 500


@pytest.fixture
def study(tmp_path):
    """A journal-file study whose trial 0 has TRIAL_PARAMS (rl-zoo3 reads `.log` storages as journals)."""
    storage = str(tmp_path / "study.log")
    created = optuna.create_study(
        storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage)), study_name="s"
    )
    created.enqueue_trial(TRIAL_PARAMS)
    created.optimize(lambda trial: (SAMPLERS[ALGO](trial, 1, 1, {}), 0.0)[1], n_trials=1)
    return storage


def test_trial_0_is_loaded_and_its_trainer_kwargs_merged(tmp_path, study):
    ignored, _ = manager(tmp_path, storage=study, study_name="s", trial_id=0).read_hyperparameters()
    assert ignored["horizon"] == 3  # rl-zoo3 alone skips trial 0 (it tests the id for truth)
    with merging_nested_hyperparameters((ALGO,)):
        loaded, _ = manager(tmp_path, storage=study, study_name="s", trial_id=0).read_hyperparameters()
        # -params still wins over the trial, and both are merged into the yml's dict
        both, _ = manager(
            tmp_path, storage=study, study_name="s", trial_id=0, hyperparams={"model_trainer_kwargs": {"critic_hidden": [16]}}
        ).read_hyperparameters()
        with pytest.raises(SystemExit, match="--trial-id 3: the study 's' has no such trial"):
            manager(tmp_path, storage=study, study_name="s", trial_id=3).read_hyperparameters()
    assert (loaded["horizon"], loaded["batch_size"], loaded["model_gradient_steps"]) == (4, 128, 2)
    assert loaded["model_trainer_kwargs"] == {**YML_TRAINER_KWARGS, "invariance_weight": 2.0}
    assert both["model_trainer_kwargs"] == {**YML_TRAINER_KWARGS, "invariance_weight": 2.0, "critic_hidden": [16]}


def test_an_optimize_sample_is_merged_into_the_yml_dict(tmp_path, monkeypatch):
    from rl_zoo3.utils import ALGOS

    built = {}

    class Stop(Exception):
        pass

    def capture(**kwargs):
        built.update(kwargs)
        raise Stop

    experiment = manager(
        tmp_path, optimize_hyperparameters=True, hyperparams={"model_trainer_kwargs": {"critic_output_dim": 8}}
    )
    with merging_nested_hyperparameters((ALGO,)):
        assert experiment.setup_experiment() is None
        monkeypatch.setitem(ALGOS, ALGO, capture)
        with pytest.raises(Stop):
            experiment.objective(optuna.trial.FixedTrial(TRIAL_PARAMS))
    assert built["model_trainer_kwargs"] == {**YML_TRAINER_KWARGS, "critic_output_dim": 8, "invariance_weight": 2.0}
    assert (built["horizon"], built["expansion_trust"]) == (4, "disagreement")


def test_the_merging_is_undone_after_the_block(tmp_path):
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.exp_manager import ExperimentManager

    register()
    read, sampler = ExperimentManager.read_hyperparameters, hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO]
    with merging_nested_hyperparameters((ALGO,)):
        assert hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO] is not sampler
    assert ExperimentManager.read_hyperparameters is read and hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO] is sampler


def test_trial_id_without_a_study_is_refused():
    with pytest.raises(SystemExit, match="--trial-id needs --storage and --study-name"):
        main(["train", "--algo", ALGO, "--env", "Pendulum-v1", "--trial-id", "0"])


def test_train_through_the_cli_records_the_merged_dict(tmp_path):
    main(
        [
            "train",
            "--algo",
            ALGO,
            "--env",
            "Pendulum-v1",
            "-n",
            "20",
            "-f",
            str(tmp_path),
            "--eval-freq",
            "-1",
            "--verbose",
            "0",
        ]
        + ["--num-threads", "1", "-params", "model_trainer_kwargs:dict(invariance_weight=0.5)", "buffer_size:100"]
    )
    model = SACSVG.load(tmp_path / ALGO / "Pendulum-v1_1" / "Pendulum-v1.zip", device="cpu")
    assert model.model_trainer_kwargs == {**YML_TRAINER_KWARGS, "invariance_weight": 0.5}
    assert model.model_trainer.critic_output_dim == 32 and model.model_trainer.invariance_weight == 0.5


# ---------------------------------------------------------------- record-video and the plots


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """
    Two runs (seeds 0, 1) of sac_svg on InvertedPendulum-v5 through the CLI: 300 random-action steps, an evaluation every
    100.
    """
    folder = tmp_path_factory.mktemp("zoo_tools") / "logs"
    for seed in ("0", "1"):
        main(
            [
                "train",
                "--algo",
                "sac_svg",
                "--env",
                "InvertedPendulum-v5",
                "-n",
                "300",
                "--eval-freq",
                "100",
                "--eval-episodes",
                "2",
            ]
            + ["-f", str(folder), "--seed", seed, "--verbose", "0", "--num-threads", "1", "-params", "buffer_size:1000"]
        )
    return folder


def on_the_runs(command: str, run_folder, *extra: str) -> list[str]:
    """The zoo command line of ``command`` on the runs of ``run_folder`` (sac_svg, InvertedPendulum-v5)."""
    return [command, "--algo", "sac_svg", "--env", "InvertedPendulum-v5", "-f", str(run_folder), *extra]


def test_record_video_writes_a_video_of_our_model(run_folder, tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", __import__("os").environ.get("MUJOCO_GL", "egl"))
    try:
        probe = gym.make("InvertedPendulum-v5", render_mode="rgb_array")
        probe.reset(seed=0)
        assert probe.render().shape[-1] == 3
        probe.close()
    except Exception as error:  # no headless OpenGL here: everything up to rendering is tested by enjoy's test
        pytest.skip(f"MuJoCo cannot render off-screen here ({type(error).__name__}: {error})")
    loaded = []
    original = SACSVG.load.__func__
    monkeypatch.setattr(
        SACSVG, "load", classmethod(lambda cls, *args, **kwargs: loaded.append(original(cls, *args, **kwargs)) or loaded[-1])
    )
    main(on_the_runs("record-video", run_folder, "-n", "25", "-o", str(tmp_path)))
    (video,) = tmp_path.glob("*sac_svg-InvertedPendulum-v5-step-0-to-step-25.mp4")
    assert video.stat().st_size > 1000
    (model,) = loaded
    assert type(model) is SACSVG and model.replay_buffer.buffer_size == 1


def test_plot_train_saves_the_monitor_returns_to_a_file(run_folder, tmp_path, monkeypatch):
    pytest.importorskip("seaborn")
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt
    from stable_baselines3.common.monitor import load_results

    shown = []
    monkeypatch.setattr(plt, "show", lambda *args, **kwargs: shown.append(True))
    plt.close("all")
    output = tmp_path / "train.png"
    main(on_the_runs("plot_train", run_folder, "-w", "1", "-o", str(output)))
    assert output.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shown == []  # saved, not shown
    assert plt.show is not None and plt.show.__name__ == "<lambda>"  # plt.show is given back after the command
    lines = {line.get_label(): line.get_ydata() for line in plt.figure("Training Episodic Reward").axes[0].get_lines()}
    assert sorted(lines) == ["InvertedPendulum-v5_1", "InvertedPendulum-v5_2"]
    for run, returns in lines.items():
        np.testing.assert_allclose(returns, load_results(str(run_folder / "sac_svg" / run))["r"].to_numpy())
    plt.close("all")


def test_all_plots_then_plot_from_file(run_folder, tmp_path, monkeypatch):
    pytest.importorskip("seaborn")
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    monkeypatch.setattr(plt, "show", lambda *args, **kwargs: None)
    main(
        [
            "all-plots",
            "-a",
            "sac_svg",
            "-e",
            "InvertedPendulum-v5",
            "-f",
            str(run_folder),
            "-o",
            str(tmp_path / "results"),
            "--no-display",
        ]
    )
    with (tmp_path / "results.pkl").open("rb") as file:
        results = pickle.load(file)
    assert list(results["InvertedPendulum-v5"]) == [f"SAC_SVG-{run_folder}"]
    summary = results["InvertedPendulum-v5"][f"SAC_SVG-{run_folder}"]
    means = []
    for run in ("InvertedPendulum-v5_1", "InvertedPendulum-v5_2"):
        with np.load(run_folder / "sac_svg" / run / "evaluations.npz") as evaluations:
            np.testing.assert_array_equal(summary["timesteps"], evaluations["timesteps"])
            means.append(evaluations["results"].mean(axis=1))
    np.testing.assert_allclose(summary["mean"], np.mean(means, axis=0))
    main(["plot-from-file", "-i", str(tmp_path / "results.pkl"), "-o", str(tmp_path / "curves.png"), "--format", "png"])
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    plt.close("all")


# ---------------------------------------------------------------- without a display


@pytest.mark.parametrize(
    "environ, platform, expected",
    [
        ({}, "linux", {"MUJOCO_GL": "egl"}),
        ({"DISPLAY": ":0"}, "linux", {}),
        ({"WAYLAND_DISPLAY": "wayland-0"}, "linux", {}),
        ({"MUJOCO_GL": "osmesa"}, "linux", {}),  # the user's choice stands
        ({}, "darwin", {}),
    ],
)
def test_the_offscreen_backend_is_chosen_only_without_a_display(environ, platform, expected):
    assert headless.headless_rendering_settings(environ, platform) == expected


class _UnrenderableEnv(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def __init__(self, error):
        self.error, self.closed = error, False

    def reset(self, seed=None, options=None):
        return np.zeros(1, dtype=np.float32), {}

    def render(self):
        raise self.error

    def close(self):
        self.closed = True


def test_a_backend_that_cannot_render_gets_one_line_naming_what_to_set(monkeypatch):
    from gymnasium.error import DependencyNotInstalled

    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    envs = [_UnrenderableEnv(RuntimeError("OSMesaCreateContextExt not found\nmore detail"))]
    problem = headless.rendering_problem(lambda: envs[0])
    assert problem.startswith("error: the env cannot render off screen with MUJOCO_GL=osmesa (RuntimeError: OSMesa")
    assert "Set MUJOCO_GL=egl" in problem and "MUJOCO_GL=osmesa (needs" not in problem and "\n" not in problem
    assert envs[0].closed
    pygame = headless.rendering_problem(lambda: _UnrenderableEnv(DependencyNotInstalled("pygame is not installed")))
    assert pygame == "error: the env cannot render: pygame is not installed"

    def unknown_env():
        raise gym.error.NameNotFound("Environment `Nope` doesn't exist.")

    assert headless.rendering_problem(unknown_env) is None  # an env that cannot be made is left to rl-zoo3 to report


def test_record_video_of_an_env_that_cannot_render_ends_in_one_line(run_folder, tmp_path):
    try:
        import pygame  # noqa: F401

        pytest.skip("pygame is installed: Pendulum renders")
    except ImportError:
        pass
    with pytest.raises(SystemExit, match=r"^error: the env cannot render: pygame is not installed"):
        main(
            [
                "record-video",
                "--algo",
                "sac_svg",
                "--env",
                "Pendulum-v1",
                "-f",
                str(run_folder),
                "-n",
                "5",
                "-o",
                str(tmp_path),
            ]
        )


def test_record_video_without_a_display_or_mujoco_gl_renders_through_egl(run_folder, tmp_path):
    if not sys.platform.startswith("linux"):
        pytest.skip("the headless choice is made on Linux only")
    environ = {key: value for key, value in os.environ.items() if key not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    probe = "import gymnasium as g; e = g.make('InvertedPendulum-v5', render_mode='rgb_array'); e.reset(); e.render()"
    if subprocess.run([sys.executable, "-c", probe], env={**environ, "MUJOCO_GL": "egl"}, capture_output=True).returncode:
        pytest.skip("EGL cannot render here")
    command = [
        sys.executable,
        "-m",
        "sb3_invariant_mbrl.zoo",
        *on_the_runs("record-video", run_folder, "-n", "10", "-o", str(tmp_path)),
    ]
    result = subprocess.run(command, env=environ, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    (video,) = tmp_path.glob("*sac_svg-InvertedPendulum-v5-step-0-to-step-10.mp4")
    assert video.stat().st_size > 1000


def test_plot_train_without_a_display_or_an_output_file_says_so(run_folder, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(headless.sys, "platform", "linux")
    with pytest.raises(SystemExit, match=r"no display to show the plot: pass -o FILE"):
        main(on_the_runs("plot-train", run_folder))


def test_plot_from_file_with_a_single_run_per_algorithm_is_refused_in_one_line(tmp_path):
    one_run = dict(timesteps=np.array([100]), mean=np.array([7.0]), std_error=np.array([0.0]), last_evals=np.float64(7.0))
    two_runs = {**one_run, "last_evals": np.array([7.0, 8.0])}
    results = {"InvertedPendulum-v5": {"SAC_SVG-logs": one_run, "SAC-logs": two_runs}, "results_table": {}}
    with (tmp_path / "results.pkl").open("wb") as file:
        pickle.dump(results, file)
    with pytest.raises(SystemExit, match=r"a single run for SAC_SVG-logs on InvertedPendulum-v5 \(rl-zoo3's plot_from_file"):
        main(["plot-from-file", "-i", str(tmp_path / "results"), "-o", str(tmp_path / "c.png"), "--format", "png"])
    assert headless.single_run_entries(results, skip_keys=["SAC_SVG-logs"]) == []
