"""Tests of the tabular proof of concept (paper Section 5): ICP, the estimators, planning, CLI, notebook."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sb3_invariant_mbrl.tabular import (
    LinearMDP,
    MLEModel,
    ProductModel,
    TransitionQuery,
    Transitions,
    collect_environments,
    evaluate_policy,
    find_parents,
    fit_icp,
    goal_reward,
    invariant_estimates,
    linear_model_invariant_mbrl,
    make_environments,
    mle_estimates,
    value_gap,
    value_iteration,
)
from sb3_invariant_mbrl.tabular import __main__ as cli
from sb3_invariant_mbrl.tabular.__main__ import main
from sb3_invariant_mbrl.tabular.estimators import resolve_parents
from sb3_invariant_mbrl.tabular.experiment import ExperimentConfig, run_experiment
from sb3_invariant_mbrl.tabular.icp import invariance_pvalue
from sb3_invariant_mbrl.tabular.planning import initial_state_distribution

REPO_ROOT = Path(__file__).resolve().parents[1]
#: The default run's table, as `python -m sb3_invariant_mbrl.tabular --seeds 10` writes it.
PUBLISHED_TABLE = REPO_ROOT / "benchmarks" / "results" / "tabular" / "table.md"
MDP = LinearMDP()
POLICIES = make_environments(MDP)
# The transition of Figure 3 (true probability 0.2 * 0.6 * 0.2 = 0.024) and one with a = +1 whose
# value an estimator that ignores the action gets badly wrong.
QUERY = TransitionQuery((0, 0, 0), 0, (1, 0, -1))
QUERY_PLUS = TransitionQuery((0, 0, 0), 1, (2, 1, 0))


def random_scm_data(seed: int, n_vars: int = 5, n_envs: int = 3, n: int = 300):
    """Linear-Gaussian SCM (random DAG in index order); environments shift non-target variables."""
    rng = np.random.default_rng(seed)
    weights = np.triu(rng.uniform(0.5, 1.5, (n_vars, n_vars)) * rng.choice([-1, 1], (n_vars, n_vars)), 1)
    weights *= rng.random((n_vars, n_vars)) < 0.6
    target = int(rng.integers(1, n_vars))
    data = []
    for env in range(n_envs):
        shift, scale = np.zeros(n_vars), np.ones(n_vars)
        if env > 0:
            hit = rng.choice([j for j in range(n_vars) if j != target], size=2, replace=False)
            shift[hit], scale[hit] = rng.normal(0, 3, 2), rng.uniform(1, 3, 2)
        x = np.zeros((n, n_vars))
        for j in range(n_vars):
            x[:, j] = x @ weights[:, j] + scale[j] * rng.normal(size=n) + shift[j]
        data.append(x)
    return data, target


@pytest.mark.parametrize("seed", range(6))
def test_icp_agrees_with_causalicp(seed):
    causalicp = pytest.importorskip("causalicp")
    data, target = random_scm_data(seed)
    ours, theirs = fit_icp(data, target, alpha=0.05), causalicp.fit(data, target, alpha=0.05)
    assert ours.estimate == theirs.estimate
    assert {frozenset(s) for s in ours.accepted_sets} == {frozenset(s) for s in theirs.accepted_sets}
    for column, pvalue in theirs.pvalues.items():
        np.testing.assert_allclose(ours.pvalues[column], pvalue, rtol=1e-6, atol=1e-12)


def test_random_scms_are_informative():
    # The agreement test above is only meaningful if some estimates are non-empty.
    estimates = [fit_icp(*random_scm_data(seed)).estimate for seed in range(6)]
    assert any(est for est in estimates)


def test_icp_recovers_mdp_parents():
    recovered = 0
    for seed in range(10):
        batches = collect_environments(MDP, POLICIES, 1000, np.random.default_rng(seed))
        recovered += [r.estimate for r in find_parents(batches)] == MDP.true_parents()
    assert recovered >= 9


def gaussian(rng, n, scale=1.0):
    return scale * rng.normal(size=n)


def test_icp_chain():
    # x0 -> x1 -> y; env 1 shifts x0, env 2 shifts x1: only x1 is an invariant predictor.
    rng = np.random.default_rng(0)
    data = []
    for shift0, shift1 in [(0, 0), (3, 0), (0, 3)]:
        x0 = gaussian(rng, 500) + shift0
        x1 = 0.8 * x0 + gaussian(rng, 500) + shift1
        y = 1.5 * x1 + gaussian(rng, 500)
        data.append(np.column_stack([x0, x1, y]))
    result = fit_icp(data, target=2)
    assert result.estimate == {1}
    assert {frozenset(s) for s in result.accepted_sets} == {frozenset({1}), frozenset({0, 1})}


def test_icp_excludes_spurious_child():
    # x0 -> y -> x2. x2 predicts y better than x0 does, but its own mechanism shifts across
    # environments, so no set containing it is invariant; ICP must return {0}.
    rng = np.random.default_rng(1)
    data = []
    for shift0, child_shift, child_scale in [(0, 0, 0.3), (2, 2, 0.3), (-2, -1, 1.0)]:
        x0 = gaussian(rng, 500) + shift0
        y = 2.0 * x0 + gaussian(rng, 500)
        x2 = y + child_shift + gaussian(rng, 500, child_scale)
        data.append(np.column_stack([x0, y, x2]))
    pooled = np.vstack(data)
    design = np.column_stack([pooled[:, [0, 2]], np.ones(len(pooled))])
    coef = np.linalg.lstsq(design, pooled[:, 1], rcond=None)[0]
    assert abs(coef[1]) > 0.5  # plain regression leans on the spurious child
    result = fit_icp(data, target=1)
    assert result.estimate == {0}
    assert all(2 not in s for s in result.accepted_sets)
    # Per-variable p-values: x0 is a significant parent, the child is not.
    assert result.pvalues[0] < 0.05 < result.pvalues[2]


def test_icp_model_violation_and_inputs():
    # The target's own mechanism changes across environments: every set is rejected.
    rng = np.random.default_rng(2)
    data = []
    for noise in (0.5, 3.0):
        x0 = gaussian(rng, 400)
        data.append(np.column_stack([x0, x0 + gaussian(rng, 400, noise)]))
    result = fit_icp(data, target=1)
    assert result.estimate is None and result.accepted_sets == []
    assert result.pvalues[0] == 1.0 and np.isnan(result.pvalues[1])
    with pytest.raises(ValueError):
        fit_icp(data[:1], target=1)
    with pytest.raises(ValueError):
        fit_icp(data, target=5)


@pytest.fixture(scope="module")
def large_batches():
    return [collect_environments(MDP, POLICIES, 300_000, np.random.default_rng(seed)) for seed in range(4)]


def test_estimators_small_samples(large_batches):
    parents = MDP.true_parents()
    truth = MDP.transition_prob(*QUERY)
    assert truth == pytest.approx(0.024)
    errors = {"MLE": [], "invariant": []}
    for batches in large_batches:
        for batch in batches:
            errors["MLE"].append(abs(mle_estimates(MDP, batch, QUERY, sizes=[1000])[0] - truth))
            errors["invariant"].append(abs(invariant_estimates(MDP, batch, QUERY, parents, sizes=[1000])[0] - truth))
    assert np.mean(errors["invariant"]) < 0.01
    assert np.mean(errors["MLE"]) > 0.015
    assert np.mean(errors["invariant"]) < 0.5 * np.mean(errors["MLE"])


def test_estimators_converge(large_batches):
    for query in (QUERY, QUERY_PLUS):
        truth = MDP.transition_prob(*query)
        inv = [invariant_estimates(MDP, b, query, MDP.true_parents())[0] for batches in large_batches for b in batches]
        np.testing.assert_allclose(inv, truth, atol=0.004)
        pooled = [mle_estimates(MDP, Transitions.concatenate(batches), query)[0] for batches in large_batches]
        assert abs(np.mean(pooled) - truth) < 0.005
    # A wrong invariant estimator (one that forgets the action) misses by far more than that margin.
    wrong = [invariant_estimates(MDP, b, QUERY_PLUS, [{0}, {1}, {2}])[0] for b in large_batches[0]]
    assert np.all(np.abs(np.array(wrong) - MDP.transition_prob(*QUERY_PLUS)) > 0.015)


def test_models_match_point_estimates():
    batches = collect_environments(MDP, POLICIES, 20_000, np.random.default_rng(3))
    pooled = Transitions.concatenate(batches)
    rng = np.random.default_rng(4)
    for parents in (MDP.true_parents(), [{0, 1, 3}, {1, 3}, set()]):
        model = ProductModel.from_transitions(MDP, pooled, parents)
        mle = MLEModel(MDP, pooled)
        for _ in range(20):
            state = tuple(rng.integers(-3, 4, 3))
            action = int(rng.choice(MDP.actions))
            query = TransitionQuery(state, action, tuple(np.array(state) + action + rng.integers(-1, 2, 3)))
            assert model.prob(*query) == pytest.approx(invariant_estimates(MDP, pooled, query, parents)[0])
            assert mle.prob(*query) == pytest.approx(mle_estimates(MDP, pooled, query)[0])


def test_product_expectation_matches_brute_force():
    values = np.random.default_rng(5).random(MDP.state_shape)
    kernel = MDP.variable_kernel()
    true_model = ProductModel.from_mdp(MDP)
    assert true_model.prob(*QUERY) == pytest.approx(MDP.transition_prob(*QUERY))
    expected = true_model.expected_next_value(values)
    for state, a in [((0, 0, 0), 1), ((-10, 4, 10), 0), ((9, -9, 2), 2)]:
        i, j, k = np.array(state) - MDP.low
        brute = np.einsum("i,j,k,ijk->", kernel[a, i], kernel[a, j], kernel[a, k], values)
        assert expected[a, i, j, k] == pytest.approx(brute)
    # A factor with no parents and one with extra parents still give proper expectations.
    batch = collect_environments(MDP, POLICIES, 5_000, np.random.default_rng(6))[0]
    odd = ProductModel.from_transitions(MDP, batch, [set(), {0, 1, 3}, {2, 3}])
    np.testing.assert_allclose(odd.expected_next_value(np.ones(MDP.state_shape)), 1.0)


def test_value_iteration_is_optimal():
    true_model = ProductModel.from_mdp(MDP)
    reward = goal_reward(MDP)
    optimal, policy = value_iteration(true_model, reward, gamma=0.9, tol=1e-9)
    bellman = (reward[None] + 0.9 * true_model.expected_next_value(optimal)).max(axis=0)
    np.testing.assert_allclose(optimal, bellman, atol=1e-7)
    assert value_gap(true_model, reward, policy, optimal) == pytest.approx(0.0, abs=1e-6)
    always_left = np.zeros(MDP.state_shape, dtype=int)
    assert np.all(evaluate_policy(true_model, reward, always_left) <= optimal + 1e-6)
    assert value_gap(true_model, reward, always_left, optimal) > 0.1


def test_algorithm1_is_near_optimal():
    true_model = ProductModel.from_mdp(MDP)
    reward = goal_reward(MDP)
    optimal, _ = value_iteration(true_model, reward)
    weights = initial_state_distribution(MDP, POLICIES)
    optimal_return = float(np.sum(weights * optimal))
    for seed in range(3):
        batches = collect_environments(MDP, POLICIES, 30_000, np.random.default_rng(seed))
        plan = linear_model_invariant_mbrl(MDP, batches, reward, icp_samples=1000)
        assert plan.parents == MDP.true_parents()
        gap_inv = value_gap(true_model, reward, plan.policy, optimal, weights=weights)
        _, mle_policy = value_iteration(MLEModel(MDP, Transitions.concatenate(batches)), reward)
        gap_mle = value_gap(true_model, reward, mle_policy, optimal, weights=weights)
        assert gap_inv < 0.03 * optimal_return
        assert gap_inv < 0.2 * gap_mle


def test_cli_end_to_end(tmp_path, capsys):
    argv = [
        "--seeds",
        "2",
        "--max-samples",
        "2000",
        "--points",
        "6",
        "--table-sizes",
        "100",
        "2000",
        "--output-dir",
        str(tmp_path),
        "--no-progress",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "| samples per env | MAE MLE | MAE invariant | value gap MLE | value gap invariant |" in printed
    for name in ("estimates_figure.png", "estimates.csv", "value_gaps.csv", "table.md"):
        assert (tmp_path / name).stat().st_size > 0
    assert (tmp_path / "estimates_figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = (tmp_path / "estimates.csv").read_text().splitlines()[0]
    assert header == "env,n_samples,estimator,mean,sem,truth"


def test_module_entry_point_without_torch(tmp_path):
    # Copy the subpackage under an empty top-level package: it must import and run from there
    # (``python -m``) without torch or Stable-Baselines3 ever being imported.
    package = tmp_path / "src" / "sb3_invariant_mbrl"
    (package / "tabular").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    for source in (REPO_ROOT / "sb3_invariant_mbrl" / "tabular").glob("*.py"):
        (package / "tabular" / source.name).write_text(source.read_text())
    # the CLI's argument checks: standard library only
    (package / "cli_args.py").write_text((REPO_ROOT / "sb3_invariant_mbrl" / "cli_args.py").read_text())
    script = (
        "import runpy, sys\n"
        "import sb3_invariant_mbrl\n"
        "assert sb3_invariant_mbrl.__file__.startswith(sys.argv[2]), sb3_invariant_mbrl.__file__\n"
        "sys.argv = ['tabular', '--seeds', '1', '--max-samples', '500', '--points', '4', '--no-plan',\n"
        "            '--no-progress', '--output-dir', sys.argv[1]]\n"
        "runpy.run_module('sb3_invariant_mbrl.tabular', run_name='__main__', alter_sys=True)\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'stable_baselines3'))\n"
        "assert not heavy, heavy\n"
    )
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=str(package.parent))
    out = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "out"), str(package)],
        cwd=tmp_path,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    assert "MAE invariant" in out and (tmp_path / "out" / "estimates_figure.png").exists()


# ---------------------------------------------------------------- bad input, the unseen rule, ICP's undefined tests


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--alpha", "2"], "argument --alpha: expected a number strictly between 0 and 1, got 2"),
        (["--alpha", "0"], "strictly between 0 and 1"),
        (["--alpha", "nan"], "strictly between 0 and 1, got nan"),
        (["--icp-samples", "0"], "argument --icp-samples: expected an integer >= 2, got 0"),
        (["--icp-samples", "-5"], "expected an integer >= 2, got -5"),
        (["--seeds", "0"], "argument --seeds: expected an integer >= 1, got 0"),
        (["--points", "0"], "argument --points: expected an integer >= 1"),
        (["--table-sizes", "0"], "argument --table-sizes: expected an integer >= 1, got 0"),
        (
            ["--max-samples", "2000", "--table-sizes", "100", "5000"],
            "table sizes must be one or more sizes in [1, max_samples=2000], got [100, 5000]",
        ),
        (["--max-samples", "100000000"], f"argument --max-samples: at most {cli.MAX_SAMPLES} samples per environment"),
        (["--max-samples", "1e6"], "expected an integer, got '1e6'"),
    ],
)
def test_cli_rejects_bad_arguments_before_running(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.setattr(cli, "run_experiment", lambda *args, **kwargs: pytest.fail("the experiment ran"))
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--output-dir", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and message in err, err


def test_cli_checks_the_output_folder_before_the_run(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "run_experiment", lambda *args, **kwargs: pytest.fail("the experiment ran"))
    (tmp_path / "a_file").write_text("")
    with pytest.raises(SystemExit) as exit_:
        main(["--output-dir", str(tmp_path / "a_file" / "out")])
    assert exit_.value.code == 2 and f"Cannot write the output {tmp_path / 'a_file' / 'out'}" in capsys.readouterr().err


def test_cli_prints_the_table_before_saving(tmp_path, capsys, monkeypatch):
    def fail(*args):
        raise PermissionError("disk full")

    monkeypatch.setattr(cli, "save_results", fail)
    code = main(
        ["--seeds", "1", "--max-samples", "300", "--points", "3", "--no-plan", "--no-progress", "--output-dir", str(tmp_path)]
    )
    out, err = capsys.readouterr()
    assert code == 1 and "| samples per env | MAE MLE | MAE invariant |" in out
    assert err.startswith(f"error: could not write the outputs to {tmp_path} (disk full)") and err.count("\n") == 1


def test_config_rejects_what_the_cli_rejects():
    for bad in (
        dict(alpha=1.5),
        dict(alpha=float("nan")),
        dict(icp_samples=1),
        dict(seeds=0),
        dict(gamma=1.0),
        dict(max_samples=500, table_sizes=(100, 1000)),
        dict(table_sizes=()),
        dict(unseen="zero"),
    ):
        with pytest.raises(ValueError):
            ExperimentConfig(**bad)


def test_unseen_parent_values_follow_one_rule_in_the_point_estimate_and_the_product_model():
    # The data never take action +1, so every factor's parent configuration with a = +1 is unseen.
    rng = np.random.default_rng(7)
    states = rng.integers(-3, 4, size=(500, 3))
    actions = rng.choice([-1, 0], size=500)
    data = Transitions(states, actions, np.clip(states + actions[:, None], MDP.low, MDP.high))
    # x^0's factor leaves x^0 out of its parents ("stay" cannot apply: uniform); the others keep x^i.
    parents = [{3}, {1, 3}, {0, 2, 3}]
    model = ProductModel.from_transitions(MDP, data, parents, unseen="stay")
    uniform = 1.0 / MDP.n_values
    for query, expected in [
        (TransitionQuery((2, 1, 0), 1, (5, 1, 0)), uniform),  # x^1, x^2 stay; x^0 anything: 1 / 21
        (TransitionQuery((2, 1, 0), 1, (2, 1, 0)), uniform),  # staying is no likelier for x^0
        (TransitionQuery((2, 1, 0), 1, (2, 2, 0)), 0.0),  # x^1 must stay
    ]:
        point = invariant_estimates(MDP, data, query, parents, unseen="stay")[0]
        assert point == pytest.approx(expected) and model.prob(*query) == pytest.approx(expected)
        assert invariant_estimates(MDP, data, query, parents, unseen="uniform")[0] == pytest.approx(uniform**3)


def test_icp_needs_two_samples_per_environment_and_rejects_undefined_tests():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="at least 2 samples per environment"):
        fit_icp([rng.normal(size=(5, 2)), rng.normal(size=(1, 2))], target=1)
    # A constant target: the intercept-only residuals are all zero, their tests undefined (NaN).
    data = [np.column_stack([rng.normal(size=20) + shift, np.ones(20)]) for shift in (0, 2)]
    assert np.isnan(invariance_pvalue([np.zeros(20), np.zeros(20)]))
    result = fit_icp(data, target=1)
    assert np.isnan(result.set_pvalues[frozenset()]) and set() in result.rejected_sets
    assert set() not in result.accepted_sets  # an undefined test never counts as accepted


# ---------------------------------------------------------------- the published table


def published_table(path: Path) -> tuple[list[str], dict[int, dict[str, float]], str]:
    """Header, rows by sample size, and caption of a table written by ``markdown_table``."""
    lines = path.read_text().strip().splitlines()
    header = [cell.strip() for cell in lines[0].strip("|").split("|")]
    rows = {}
    for line in lines[2:]:
        if not line.startswith("|"):
            break
        cells = [float(cell) for cell in line.strip("|").split("|")]
        rows[int(cells[0])] = dict(zip(header, cells))
    return header, rows, lines[-1]


def test_the_reproduction_log_shows_the_published_table():
    table = PUBLISHED_TABLE.read_text().strip()
    assert table in (REPO_ROOT / "research" / "reproduction.md").read_text()


def test_the_published_table_is_what_the_default_run_measures():
    # The default run (benchmarks/results/tabular/table.md) restricted to the table rows of 100 and 1000 samples, whose
    # value gaps are cheap to plan; the MAE at 300000 (the curves' last point) is checked too.
    header, rows, caption = published_table(PUBLISHED_TABLE)
    assert header == ["samples per env", "MAE MLE", "MAE invariant", "value gap MLE", "value gap invariant"]
    result = run_experiment(ExperimentConfig(table_sizes=(100, 1000)))
    table = result.table().set_index("samples per env")
    for n in (100, 1000):
        for column in header[1:]:
            assert table.loc[n, column] == pytest.approx(rows[n][column], abs=5e-5), (n, column)
    last = result.curves[result.curves["n_samples"] == 300_000]
    for name in ("MLE", "invariant"):
        mae = (last.loc[last["estimator"] == name, "estimate"] - result.truth).abs().mean()
        assert mae == pytest.approx(rows[300_000][f"MAE {name}"], abs=5e-5)
    assert sum(result.icp_recovered) == 9 and "found the true parents in 9/10 seeds" in caption
    # The claims the docs make from it: the invariant estimate is the better one from 1000 samples on.
    assert all(rows[n]["MAE invariant"] < rows[n]["MAE MLE"] / 3 for n in (1000, 10_000, 100_000, 300_000))
    assert all(rows[n]["value gap invariant"] < rows[n]["value gap MLE"] / 3 for n in rows)


def test_table_columns_mean_what_their_names_say():
    # Recompute each column of a small run from the estimators and the planner, not from the experiment's code.
    config = ExperimentConfig(seeds=2, max_samples=3000, n_points=4, table_sizes=(100, 3000))
    table = run_experiment(config).table().set_index("samples per env")
    truth = MDP.transition_prob(*QUERY)
    true_model, reward = ProductModel.from_mdp(MDP), goal_reward(MDP)
    optimal, _ = value_iteration(true_model, reward, 0.9)
    weights = initial_state_distribution(MDP, POLICIES)
    errors = {(n, name): [] for n in (100, 3000) for name in ("MLE", "invariant")}
    gaps = {key: [] for key in errors}
    for seed in range(2):
        batches = collect_environments(MDP, POLICIES, 3000, np.random.default_rng(seed))
        parents = resolve_parents(MDP, [r.estimate for r in find_parents([b.head(1000) for b in batches])])
        for n in (100, 3000):
            for batch in batches:
                errors[n, "MLE"].append(abs(mle_estimates(MDP, batch, QUERY, sizes=[n])[0] - truth))
                errors[n, "invariant"].append(abs(invariant_estimates(MDP, batch, QUERY, parents, sizes=[n])[0] - truth))
            heads = [b.head(n) for b in batches]
            mle_policy = value_iteration(MLEModel(MDP, Transitions.concatenate(heads)), reward, 0.9)[1]
            invariant_policy = linear_model_invariant_mbrl(MDP, heads, reward, parents=parents).policy
            gaps[n, "MLE"].append(value_gap(true_model, reward, mle_policy, optimal, 0.9, weights))
            gaps[n, "invariant"].append(value_gap(true_model, reward, invariant_policy, optimal, 0.9, weights))
    for (n, name), values in errors.items():
        assert table.loc[n, f"MAE {name}"] == pytest.approx(np.mean(values), rel=1e-12)
        assert table.loc[n, f"value gap {name}"] == pytest.approx(np.mean(gaps[n, name]), rel=1e-12)
    # The columns differ, so a swap of the labels or a signed error would show.
    assert table.loc[100, "MAE MLE"] != pytest.approx(table.loc[100, "MAE invariant"], rel=0.05)


def test_notebook_executes():
    pytest.importorskip("ipykernel", reason="ipykernel is needed to run the notebook")
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    path = REPO_ROOT / "notebooks" / "linear_mdp_icp.ipynb"
    notebook = nbformat.read(path, as_version=4)
    # jupyter_client falls back to ipykernel's own "python3" spec (on sys.executable) if none is installed.
    client = nbclient.NotebookClient(
        notebook, kernel_name="python3", timeout=120, resources={"metadata": {"path": str(REPO_ROOT)}}
    )
    client.execute()
    errors = [o for c in notebook.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
