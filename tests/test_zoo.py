"""The rl-zoo CLI, the zoo_hyperparams files and the paper-table runner."""

import csv
import inspect
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml

from sb3_invariant_mbrl import SACSVG
from sb3_invariant_mbrl.zoo import ALGORITHMS, algorithm_class, default_conf_file, register
from sb3_invariant_mbrl.zoo.__main__ import main, with_default_conf_file
from sb3_invariant_mbrl.zoo.hyperparams_opt import CONVERTERS, SAMPLERS, TRUST_RULES
from tests.conftest import experiment_manager

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
# A Pendulum run short enough for tests: value expansion is on for its last 100 steps.
TINY = ["-n", "300", "--eval-freq", "150", "--eval-episodes", "1", "--seed", "0", "--num-threads", "1"]
TINY_PARAMS = ["-params", "learning_starts:100", "value_expansion_starts:200"]


def _paper_tables():
    from benchmarks import paper_tables

    return paper_tables


def _yml_entries() -> list[tuple[str, str]]:
    entries = []
    for algo in ALGORITHMS:
        with open(default_conf_file(algo)) as f:
            entries += [(algo, env) for env in yaml.safe_load(f)]
    return entries


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """Train sac_svg on Pendulum-v1 through the CLI (a subprocess, as a user would) and return its run folder."""
    folder = tmp_path_factory.mktemp("zoo")
    command = [sys.executable, "-m", "sb3_invariant_mbrl.zoo", "train", "--algo", "sac_svg", "--env", "Pendulum-v1"]
    command += [*TINY, "-f", "tmp", "--save-replay-buffer", "-tb", "tb", "--verbose", "0", *TINY_PARAMS]
    result = subprocess.run(command, cwd=folder, env=ENV, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return folder / "tmp"


def test_register_fills_rl_zoo_tables():
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.utils import ALGOS

    assert register() == list(ALGORITHMS)
    for name in ALGORITHMS:
        assert ALGOS[name] is algorithm_class(name)
        assert hyperparams_opt.HYPERPARAMS_SAMPLER[name] is SAMPLERS[name]
        assert hyperparams_opt.HYPERPARAMS_CONVERTER[name] is CONVERTERS[name]
    assert issubclass(ALGOS["invariant_sac_svg"], SACSVG)


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_sampler_and_converter_agree(algo):
    params = {
        "horizon": 4,
        "learning_rate": 3e-4,
        "model_learning_rate": 1e-3,
        "batch_size_pow": 8,
        "model_batch_size_pow": 6,
        "model_gradient_steps": 2,
        "tau": 0.005,
        "one_minus_gamma": 0.01,
        "expansion_trust": "in_range",
        "invariance_weight": 2.0,
    }
    params = {key: value for key, value in params.items() if algo.startswith("invariant_") or key != "invariance_weight"}
    sampled = SAMPLERS[algo](optuna.trial.FixedTrial(params), 1, 1, {})
    assert sampled == CONVERTERS[algo](params)
    assert (sampled["batch_size"], sampled["model_batch_size"], sampled["horizon"]) == (256, 64, 4)
    assert sampled["gamma"] == pytest.approx(0.99)
    assert (sampled["expansion_trust"], sampled["expansion_trust_kwargs"]) == ("in_range", {})
    assert set(sampled) <= set(inspect.signature(SACSVG.__init__).parameters) | {"model_trainer_kwargs"}


#: A raw sac_svg trial without ``expansion_trust`` (as stored before the rule was searched).
SVG_TRIAL = dict(horizon=3, learning_rate=3e-4, model_learning_rate=1e-3, batch_size_pow=6, model_batch_size_pow=5)
SVG_TRIAL.update(model_gradient_steps=1, tau=0.005, one_minus_gamma=0.01)


def _tiny_svg(**kwargs) -> SACSVG:
    return SACSVG("Pendulum-v1", learning_starts=10, buffer_size=200, policy_kwargs=dict(net_arch=[8]), **kwargs)


@pytest.mark.parametrize("rule", TRUST_RULES)
def test_each_sampled_trust_rule_reaches_the_agent_and_replaces_the_yml_options(rule):
    sampled = SAMPLERS["sac_svg"](optuna.trial.FixedTrial({**SVG_TRIAL, "expansion_trust": rule}), 1, 1, {})
    # the yml's options of another rule must not reach the sampled one (each rule refuses options it does not take)
    yml = dict(expansion_trust="error", expansion_trust_kwargs=dict(tolerance=0.5))
    model = _tiny_svg(**{**yml, **sampled})
    assert (model.expansion_trust_rule is None) == (rule == "none")
    assert rule == "none" or model.expansion_trust_rule.name == rule


def test_a_trial_stored_before_the_trust_rule_was_searched_keeps_the_yml_rule():
    converted = CONVERTERS["sac_svg"](SVG_TRIAL)
    assert "expansion_trust" not in converted and "expansion_trust_kwargs" not in converted
    assert _tiny_svg(expansion_trust="in_range", **converted).expansion_trust_rule.name == "in_range"


def test_default_conf_file_only_when_missing():
    args = with_default_conf_file(["--algo", "sac_svg", "--env", "Pendulum-v1"])
    assert args[-2:] == ["--conf-file", str(default_conf_file("sac_svg"))]
    assert Path(args[-1]).name == "sac_svg.yml"
    for given in (
        ["--algo", "sac_svg", "-conf", "my.yml"],
        ["--algo=invariant_sac_svg", "--conf-file=my.yml"],
        ["--algo", "sac"],
    ):
        assert with_default_conf_file(given) == given


@pytest.mark.parametrize(("algo", "env_id"), _yml_entries())
def test_every_yml_entry_loads_and_builds(algo, env_id, tmp_path):
    """rl-zoo3 reads and pre-processes the entry, every key is a constructor argument, and the model builds."""

    register()
    accepted = set(inspect.signature(SACSVG.__init__).parameters) | set(
        inspect.signature(algorithm_class(algo).__init__).parameters
    )
    manager = experiment_manager(algo, env_id, tmp_path, {"buffer_size": 1000})
    hyperparams, _saved = manager.read_hyperparameters()
    processed, _wrapper, callbacks, _vec_wrapper = manager._preprocess_hyperparams(dict(hyperparams))
    assert set(processed) <= accepted, set(processed) - accepted
    assert isinstance(processed["policy_kwargs"]["net_arch"], list)
    if "Pendulum" in env_id:
        assert [type(callback).__name__ for callback in callbacks] == ["ModelTestErrorCallback"]

    model, _saved = manager.setup_experiment()
    try:
        assert isinstance(model, algorithm_class(algo))
        assert model.horizon == 3 and model.replay_buffer.buffer_size == 1000
        assert model.model_trainer is not None
        if algo == "invariant_sac_svg":
            assert type(model.model_trainer).__name__ == "InvariantModelTrainer"
        reference_dims = {"Ant-v5": 27, "Humanoid-v5": 45, "HumanoidTruncatedObs-v4": 45, "HumanoidTruncatedObs-v5": 45}
        if env_id in reference_dims:  # the reference's (MBPO's) observations
            assert model.observation_space.shape == (reference_dims[env_id],)
    finally:
        model.env.close()


def test_cli_train_saves_a_model_our_class_loads(trained):
    run = trained / "sac_svg" / "Pendulum-v1_1"
    model = SACSVG.load(run / "Pendulum-v1.zip", device="cpu")
    assert type(model) is SACSVG and model.num_timesteps == 300
    assert model.dynamics_kwargs["gru_hidden"] == 64  # the default conf file's Pendulum entry
    assert model.value_expansion_starts == 200  # the -params override
    assert (run / "replay_buffer.pkl").is_file()
    with np.load(run / "evaluations.npz") as evaluations:
        assert list(evaluations["timesteps"]) == [150, 300]
    saved = yaml.load((run / "Pendulum-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(saved)["horizon"] == 3


def test_enjoy_runs_without_a_full_replay_buffer(trained, monkeypatch, capsys):
    loaded = []
    original = SACSVG.load.__func__

    def spy(cls, *args, **kwargs):
        loaded.append(original(cls, *args, **kwargs))
        return loaded[-1]

    monkeypatch.setattr(SACSVG, "load", classmethod(spy))
    main(
        [
            "enjoy",
            "--algo",
            "sac_svg",
            "--env",
            "Pendulum-v1",
            "-f",
            str(trained),
            "--no-render",
            "-n",
            "250",
            "--device",
            "cpu",
        ]
    )
    assert "Mean reward" in capsys.readouterr().out  # one whole 200-step episode was played
    (model,) = loaded
    assert model.replay_buffer.buffer_size == 1
    assert model.replay_buffer.observations.nbytes < 1000
    # without the CLI's help, loading allocates the trained buffer size
    assert (
        original(SACSVG, trained / "sac_svg" / "Pendulum-v1_1" / "Pendulum-v1.zip", device="cpu").replay_buffer.buffer_size
        == 100_000
    )


def test_optimize_two_trials_in_memory(tmp_path):
    main(
        ["train", "--algo", "invariant_sac_svg", "--env", "Pendulum-v1", "-optimize", "--n-trials", "2", "-n", "120"]
        + ["--n-evaluations", "1", "--eval-episodes", "1", "--sampler", "random", "--pruner", "none", "--no-optim-plots"]
        + ["-f", str(tmp_path), "--seed", "0", "--num-threads", "1", "--verbose", "0"]
        + ["-params", "learning_starts:100", "value_expansion_starts:110"]
    )
    (report,) = (tmp_path / "invariant_sac_svg").glob("report_Pendulum-v1_2-trials-120-random-none_*.csv")
    rows = list(csv.DictReader(report.open()))
    assert [row["state"] for row in rows] == ["COMPLETE", "COMPLETE"]
    assert all(int(row["params_horizon"]) in (2, 3, 4, 5) and float(row["params_invariance_weight"]) > 0 for row in rows)
    assert all(row["params_expansion_trust"] in TRUST_RULES for row in rows)


def _fake_evaluations(root: Path, run, returns_at_200k: float) -> None:
    folder = run.folder(root) / run.algo / f"{run.env}_1"
    folder.mkdir(parents=True)
    results = np.array([[0.0, 0.0, 0.0], [returns_at_200k - 10, returns_at_200k, returns_at_200k + 10]])
    np.savez(folder / "evaluations.npz", timesteps=np.array([100_000, 200_000]), results=results, ep_lengths=np.ones((2, 3)))


def test_table_markdown_on_fake_evaluations(tmp_path):
    tables = _paper_tables()
    for seed, value in enumerate([1000.0, 2000.0, 3000.0]):
        _fake_evaluations(tmp_path, tables.Run("sac_svg", "HalfCheetah-v4", 3, seed), value)
    for seed, value in enumerate([500.0, 700.0]):  # the third seed is missing
        _fake_evaluations(tmp_path, tables.Run("invariant_sac_svg", "HalfCheetah-v4", 3, seed), value)
    common = [
        "--collect-only",
        "--root",
        str(tmp_path),
        "--envs",
        "HalfCheetah-v4",
        "--horizons",
        "3",
        "--seeds",
        "0",
        "1",
        "2",
    ]

    markdown = tables.main([*common, "--table", "2"])
    lines = markdown.splitlines()
    assert "| | Cheetah (HalfCheetah-v4) |" in lines
    assert "| SAC-SVG H-3 (paper) | 7296 ± 462 |" in lines
    # seeds' means 1000, 2000, 3000: mean 2000, std. error 1000 / sqrt(3) = 577
    assert "| SAC-SVG H-3 (this run) | 2000 ± 577 |" in lines
    assert "| Ours H-3 (paper) | 7253 ± 395 |" in lines
    assert "| Ours H-3 (this run) | 600 ± 100 (n=2) |" in lines
    assert (tmp_path / "table2.md").read_text() == markdown

    table1 = tables.main([*common, "--table", "1", "--algos", "sac_svg"]).splitlines()
    assert table1[4:6] == ["| *PETS (paper) | 2288 ± 510 |", "| *POPLIN-A (paper) | 1562 ± 568 |"]
    assert "| SAC-SVG H-3 (paper) | 8211 ± 408 |" in table1 and "| SAC-SVG H-3 (this run) | 2000 ± 577 |" in table1

    at_100k = tables.main([*common, "--report-at", "100000", "--algos", "sac_svg"]).splitlines()
    assert "| SAC-SVG H-3 (this run) | 0 ± 0 |" in at_100k and not any("(paper)" in line for line in at_100k)
    # no evaluation within --eval-freq of the step: no number
    assert (
        tables.return_at(tables.evaluations_file(tables.Run("sac_svg", "HalfCheetah-v4", 3, 0), tmp_path), 150_000, 5000)
        is None
    )


def test_table_runner_smoke_on_pendulum(tmp_path):
    command = [sys.executable, str(REPO / "benchmarks" / "paper_tables.py"), "--envs", "Pendulum-v1", "--algos", "sac_svg"]
    command += [
        "--horizons",
        "3",
        "--seeds",
        "0",
        "--steps",
        "300",
        "--eval-freq",
        "150",
        "--eval-episodes",
        "1",
        "--root",
        "runs",
    ]
    command += ["--hyperparams", "learning_starts:100", "value_expansion_starts:200"]
    result = subprocess.run(command, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "1 of 1 runs to train" in result.stderr and "FAILED" not in result.stderr
    row = next(line for line in result.stdout.splitlines() if line.startswith("| SAC-SVG H-3 (this run)"))
    assert float(row.split("|")[2]) < 0  # one seed: a number, no error bar
    assert (
        tmp_path / "runs" / "sac_svg" / "h3" / "Pendulum-v1" / "seed0" / "sac_svg" / "Pendulum-v1_1" / "Pendulum-v1.zip"
    ).is_file()


def test_bare_names_of_every_string_option_are_quoted_and_python_constants_are_not():
    from sb3_invariant_mbrl.zoo.__main__ import with_quoted_names

    args = ["-params", "model_trainer:causal", "expansion_trust:error", "target_entropy:auto", "expansion_trust:None"]
    quoted = ["-params", "model_trainer:'causal'", "expansion_trust:'error'", "target_entropy:'auto'", "expansion_trust:None"]
    assert with_quoted_names(args) == quoted
    assert with_quoted_names(["horizon:three", "model_trainer:'mle'", "compile_model:True"]) == [
        "horizon:three",
        "model_trainer:'mle'",
        "compile_model:True",
    ]


@pytest.mark.parametrize(
    ("params", "message"),
    [
        (["expansion_trust:bogus"], "error: Unknown expansion_trust 'bogus'. Available: ['in_range'] or None"),
        (["model_trainer:bogus"], "error: Unknown model_trainer 'bogus'"),
        (["preset:bogus"], "error: Unknown preset 'bogus'"),
        (["model_trainer:causal", "model_trainer_kwargs:dict(variable_hidden=[-4])"], "error: variable_hidden must be"),
    ],
)
def test_a_bad_name_on_the_command_line_is_one_line_and_exit_2(tmp_path, capsys, params, message):
    argv = ["train", "--algo", "sac_svg", "--env", "Pendulum-v1", "-f", str(tmp_path), *TINY, "-params", *params]
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and err.startswith(message), err
