"""Issue 40's calibration of drop_test: the rule written before the runs, applied as written, and the stages' inputs."""

import json

import pytest

from benchmarks import parent_test_calibration as calibration
from benchmarks.parent_test_calibration import ROUNDS, Setting, walker_ratios
from sb3_invariant_mbrl.trainers import make_trainer

ENVS = ["SpuriousCorrelation-v0", "SpuriousCorrelation-Large-v0"]
RISE = ROUNDS["rise"]
settings = RISE.settings


def label(min_rise: float, fdr: float) -> str:
    """A first-round setting's label."""
    return RISE.label(Setting("error", min_rise, fdr))


def choose(f1, ratios, envs):
    return calibration.choose(RISE, f1, ratios, envs)


def f1_table(values: dict[str, float], small_n: float = 0.5) -> dict:
    """Every setting's F1: ``values`` at N = 4000 and 16000 (0.99 where not named), ``small_n`` at N = 1000."""
    return {
        RISE.label(setting): {env: {1000: small_n, 4000: values.get(RISE.label(setting), 0.99), 16000: 0.99} for env in ENVS}
        for setting in settings()
    }


def complete_testbed(labels: list[str]) -> list[dict]:
    """Every testbed run of a round, each setting at F1 1.0."""
    from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS

    return [
        dict(env=env, size=size, seed=seed, scored=1, f1=dict.fromkeys(labels, 1.0), edges={})
        for env in TESTBED_ENVS
        for size in (1000, 4000, 16000)
        for seed in (100, 101, 102)
    ]


def walker_rows(errors: dict[str, float]) -> list[dict]:
    """Walker2d-v4 rows at every N and seed of the protocol, each trainer's shifted 1-step error as given."""
    return [
        dict(trainer=trainer, seed=seed, size=size, test="shifted", horizon=1, error=error)
        for trainer, error in errors.items()
        for seed in (100, 101, 102)
        for size in (5000, 20000, 80000)
    ]


def test_the_lowest_walker_ratio_wins_among_the_settings_that_keep_the_graph():
    ratios = {RISE.label(setting): 1.0 for setting in settings()}
    ratios[label(0.05, 0.05)] = 0.80  # the best ratio, but its graph fails the bar
    ratios[label(0.1, 0.01)] = 0.85
    f1 = f1_table({label(0.05, 0.05): 0.94})
    assert choose(f1, ratios, ENVS) == label(0.1, 0.01)  # N = 1000's F1 (0.5) does not count


def test_ties_within_the_margin_go_to_the_sparser_mask_then_the_smaller_fdr():
    ratios = {RISE.label(setting): 1.0 for setting in settings()}
    ratios[label(0.05, 0.01)] = 0.850
    ratios[label(0.2, 0.05)] = 0.859  # within 0.01: the larger min_rise wins
    ratios[label(0.2, 0.01)] = 0.859  # ... then the smaller fdr
    assert choose(f1_table({}), ratios, ENVS) == label(0.2, 0.01)
    ratios[label(0.2, 0.05)] = ratios[label(0.2, 0.01)] = 0.861  # just outside the margin
    assert choose(f1_table({}), ratios, ENVS) == label(0.05, 0.01)


def test_no_setting_becomes_a_default_when_none_keeps_the_graph_or_none_was_fit():
    ratios = {RISE.label(setting): 0.5 for setting in settings()}
    assert choose(f1_table({RISE.label(setting): 0.9 for setting in settings()}), ratios, ENVS) is None
    assert choose(f1_table({}), {}, ENVS) is None
    one_variant = {name: {ENVS[0]: by_env[ENVS[0]]} for name, by_env in f1_table({}).items()}
    assert choose(one_variant, ratios, ENVS) is None  # a variant without records is not a pass


def test_walker_ratios_pair_each_fit_with_mle_on_the_same_seed_and_size():
    rows = [
        dict(trainer="mle", seed=100, size=5000, test="shifted", horizon=1, error=2.0),
        dict(trainer="mle", seed=101, size=5000, test="shifted", horizon=1, error=4.0),
        dict(trainer=label(0.1, 0.05), seed=100, size=5000, test="shifted", horizon=1, error=1.0),
        dict(trainer=label(0.1, 0.05), seed=101, size=5000, test="shifted", horizon=1, error=4.0),
        dict(trainer=label(0.1, 0.05), seed=101, size=5000, test="shifted", horizon=3, error=99.0),  # not H = 1
        dict(trainer=label(0.1, 0.05), seed=101, size=5000, test="in_distribution", horizon=1, error=99.0),
        dict(trainer=label(0.2, 0.05), seed=102, size=5000, test="shifted", horizon=1, error=1.0),  # no MLE pair
    ]
    assert walker_ratios(RISE, rows) == {label(0.1, 0.05): pytest.approx(0.75)}


@pytest.mark.parametrize("name", sorted(ROUNDS))
def test_the_walker_command_names_every_setting_with_options_the_causal_trainer_takes(name):
    calibration_round = ROUNDS[name]
    command = calibration.walker_command(calibration_round)
    labels = command[command.index("--trainers") + 1 : command.index("--trainer-kwargs")]
    comparators = [comparator for comparator, _ in calibration_round.comparators]
    assert labels == ["mle", *(f"{trainer}=causal" for trainer in [*comparators, *calibration_round.labels()])]
    options = json.loads(command[command.index("--trainer-kwargs") + 1])
    assert len(options) == len(comparators) + len(calibration_round.settings()) >= 4
    for option_name, kwargs in options.items():
        assert option_name.isidentifier()
        trainer = make_trainer("causal", **kwargs)  # refused here if an option were wrong
        if option_name in comparators:
            continue
        assert trainer.discovery_name == "drop_test"
        rule = trainer.discovery_kwargs
        setting = Setting(rule["rise_scale"], rule["min_rise"], rule["fdr"], rule.get("floor_decay", 0.0))
        assert setting in calibration_round.settings() and option_name == calibration_round.label(setting)
    assert command[command.index("--sizes") + 1 : command.index("--sizes") + 4] == ["5000", "20000", "80000"]
    assert "--resume" in command and str(calibration_round.walker_csv) in command


def test_the_rounds_keep_their_records_apart():
    share = ROUNDS["share"]
    assert share.runs != RISE.runs and share.walker_csv != RISE.walker_csv and share.output != RISE.output
    assert set(share.labels()).isdisjoint(RISE.labels())
    assert RISE.runs.name == "calibration"  # the first round's committed records stay where they are


def test_the_report_waits_for_every_run_before_it_applies_the_rule(tmp_path, monkeypatch):
    record = dict(env=ENVS[0], size=4000, seed=100, scored=400, f1={RISE.label(s): 1.0 for s in settings()}, edges={})
    text = calibration.table(RISE, [record], [])
    assert "Testbed runs recorded: 1 of 18" in text and "Walker2d-v4 fits recorded: 0 of 63" in text
    assert "Not decided" in text and calibration.CALIBRATION_RULE in text
    share = ROUNDS["share"]
    share_record = dict(record, f1={name: 1.0 for name in share.labels()})
    text = calibration.table(share, [share_record], [])
    assert calibration.SHARE_CALIBRATION_RULE in text and "Not decided" in text and "--round share" in text


def test_the_walker_stage_needs_its_buffer(monkeypatch, tmp_path):
    monkeypatch.setattr(calibration, "WALKER_BUFFER", tmp_path / "missing.pkl")
    monkeypatch.setattr(calibration, "ROOT", tmp_path)
    with pytest.raises(SystemExit, match="missing.pkl is missing: run --stage collect first"):
        calibration.main(["--stage", "walker"])


def test_a_complete_testbed_that_no_setting_passes_decides_without_the_walker_fits():
    from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS

    records = [
        dict(env=env, size=size, seed=seed, scored=1, f1={RISE.label(s): 0.9 for s in settings()}, edges={})
        for env in TESTBED_ENVS
        for size in (1000, 4000, 16000)
        for seed in (100, 101, 102)
    ]
    text = calibration.table(RISE, records, [])
    assert "none becomes a default, whatever the Walker2d-v4 fits would give" in text and "0.900 at worst" in text
    records[0]["f1"] = {RISE.label(s): 1.0 for s in settings()}  # N = 1000 does not count: still no pass
    assert "none becomes a default" in calibration.table(RISE, records, [])
    for record in records:
        record["f1"] = {RISE.label(s): 1.0 for s in settings()}
    assert "Not decided" in calibration.table(RISE, records, [])  # they pass: the Walker2d-v4 fits decide


def test_the_separation_table_reads_the_least_true_edge_and_the_largest_non_edge():
    statistics = dict(
        parents=[[1, 1, 0], [0, 1, 1]],
        mean_rise=[[9.0, 0.2, 0.05], [0.01, 9.0, 0.5]],  # the self-edges' 9.0 never count
        full_error=[0.1, 1.0],
        change_variance=[1.0, 2.0],
    )
    record = dict(env=ENVS[0], size=4000, seed=100, scored=1, f1={}, edges={}, statistics=statistics)
    rows = calibration.separation([record])
    # true edges: 0.2 (share 0.2, relative 2.0) and 0.5 (share 0.25, relative 0.5); non-edges: 0.05 (0.05, 0.5),
    # 0.01 (0.005, 0.01)
    assert rows[-1] == f"| {ENVS[0]} | 4000 | 100 | 0.2000 | 0.0500 | 0.50 | 0.50 |"
    assert calibration.separation([]) == []
    first_round = {key: value for key, value in record.items() if key != "statistics"}
    assert calibration.separation([first_round]) == []


def test_the_third_round_prefers_a_variance_share_on_a_tie_and_replaces_drop_only_if_it_beats_it():

    band = ROUNDS["band"]
    records = complete_testbed(band.labels())
    errors = dict.fromkeys(band.labels(), 0.99) | {"mle": 1.0, "drop": 0.9}
    errors |= {"rise1p2_fdr0p01": 0.845, "share0p04_fdr0p01": 0.85}  # within 0.01 of the best: the variance share

    text = calibration.table(band, records, walker_rows(errors))
    assert "Walker2d-v4 fits recorded: 72 of 72" in text and "| drop (comparator) |" in text
    assert "The rule chooses `share0p04_fdr0p01`. Its ratio 0.850 is below `drop`'s 0.900: it becomes" in text
    errors["drop"] = 0.8
    text = calibration.table(band, records, walker_rows(errors))
    assert "Its ratio 0.850 is not below `drop`'s 0.800: it does not become the causal trainer's default." in text


def test_the_per_size_table_pairs_each_fit_with_mle_at_its_n():
    rows = [
        dict(trainer=trainer, seed=seed, size=size, test=test, horizon=horizon, error=error * (2 if size == 80000 else 1))
        for trainer, error in (("mle", 2.0), ("drop", 3.0))
        for seed in (100, 101)
        for size in (5000, 80000)
        for test in ("shifted", "in_distribution")
        for horizon in (1, 3)
    ]
    rows[-1] = dict(rows[-1], error=12.0)  # drop, seed 101, N = 80000, in distribution, H = 3: 12 / 4
    lines = calibration.per_size(rows, ["drop"])
    assert "| trainer | slice | H | N=5000 | N=80000 |" in lines
    assert "| drop | shifted | 1 | 1.50 | 1.50 |" in lines
    assert "| drop | in_distribution | 3 | 1.50 | 2.25 |" in lines  # (1.5 + 3.0) / 2
    assert calibration.per_size([], ["drop"]) == []


def test_the_fourth_round_keeps_the_incumbent_on_a_tie_and_says_when_a_decaying_floor_beats_it():

    decay = ROUNDS["decay"]
    assert decay.labels() == [
        "share0p04_fdr0p01",
        "share0p04_fdr0p01_decay0p5",
        "share0p06_fdr0p01_decay0p5",
        "share0p08_fdr0p01_decay0p5",
    ]
    assert decay.incumbent == decay.labels()[0] and decay.discovery_kwargs(decay.settings()[0]) == dict(
        min_rise=0.04, fdr=0.01, rise_scale="variance"
    )  # the incumbent as the third round fit it
    records = complete_testbed(decay.labels())
    errors = {"mle": 1.0, "share0p04_fdr0p01": 0.95, "share0p04_fdr0p01_decay0p5": 0.945}
    errors |= {"share0p06_fdr0p01_decay0p5": 0.99, "share0p08_fdr0p01_decay0p5": 0.99}

    text = calibration.table(decay, records, walker_rows(errors))  # 0.945 is within 0.01 of the incumbent's 0.95
    assert "Walker2d-v4 fits recorded: 45 of 45" in text
    assert "The rule chooses `share0p04_fdr0p01`. It is the incumbent: the default stays." in text
    errors["share0p04_fdr0p01_decay0p5"] = 0.90
    text = calibration.table(decay, records, walker_rows(errors))
    assert "chooses `share0p04_fdr0p01_decay0p5`. Its ratio 0.900 beats the incumbent `share0p04_fdr0p01`'s 0.950" in text
    for record in records:  # a decaying floor that loses the testbed's graph cannot win
        if record["size"] == 16000:
            record["f1"]["share0p04_fdr0p01_decay0p5"] = 0.9
    assert "The rule chooses `share0p04_fdr0p01`." in calibration.table(decay, records, walker_rows(errors))
