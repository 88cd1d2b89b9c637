"""benchmarks/expansion.py: every diagnosis run is planned once, and the tables show what its record holds."""

from benchmarks import agents, expansion
from benchmarks import expansion_evidence as evidence


def test_every_diagnosis_run_trains_a_registered_agent_once():
    assert len(set(expansion.DIAGNOSIS)) == len(expansion.DIAGNOSIS)
    for _, label in expansion.DIAGNOSIS + expansion.CAUSAL_DIAGNOSIS:
        assert expansion.AGENT_OF[label] in agents.AGENTS
    assert len(expansion.DIAGNOSIS) == 11 and not any("causal" in label for _, label in expansion.DIAGNOSIS)
    dense = agents.AGENTS["SACSVG-H3-causal-dense-small"].kwargs
    assert dense["model_trainer"] == "causal" and dense["model_trainer_kwargs"] == {"discovery": "dense"}
    late = agents.AGENTS["SACSVG-H3-late-small"].kwargs
    assert late["value_expansion_starts"] == 10_000 and late["horizon"] == 3
    assert [agents.AGENTS[f"SACSVG-H{h}-small"].kwargs["horizon"] for h in (1, 2, 3)] == [1, 2, 3]


def test_diagnosis_table_shows_each_interval_of_each_run_and_a_dash_where_nothing_was_logged():
    record = dict(
        algorithm="SACSVG-H3",
        env="Walker2d-v4",
        seed=0,
        checkpoints=[5000, 10000],
        returns=[12.0, 345.6],
        train_seconds=600.0,
        metrics={"model_error/model/h1": [None, 0.0123], "train/expansion_model_share": [0.5, 0.25]},
    )
    text = "\n".join(expansion.diagnosis_lines([record]))
    assert "### Walker2d-v4" in text and "### Humanoid-v4" not in text
    assert "| SACSVG-H3 | 5k | 12.0 | - | - | 0.5 | - | - | - | - | - |" in text
    assert "| SACSVG-H3 | 10k | 345.6 | 0.0123 | - | 0.25 | - | - | - | - | - |" in text
    assert "SACSVG-H3 10" in text  # minutes of training


def end_record(label: str, env_id: str, seed: int, final: float, **extra) -> dict:
    checkpoints = evidence.CHECKPOINTS
    returns = [final * (i + 1) / len(checkpoints) for i in range(len(checkpoints))]
    return dict(
        algorithm=label, env=env_id, seed=seed, checkpoints=checkpoints, returns=returns, seconds_per_step=0.01, **extra
    )


def evidence_records(final_of) -> list[dict]:
    """Every planned run, its return at 50k ``final_of(label, env, seed)``."""
    return [end_record(label, env_id, seed, final_of(label, env_id, seed)) for label, env_id, seed in evidence.planned_runs()]


ALL_CHEAP = {rule: 1.1 for rule in evidence.RULES}


def helps_everywhere(label: str, env_id: str, seed: int) -> float:
    """A return at 50k where in_range adds 50 and disagreement 5 on every env, for every agent."""
    return 100.0 + seed + (50.0 if label.endswith("-in_range") else 0.0) + (5.0 if label.endswith("-disagreement") else 0.0)


def test_a_rule_that_helps_everywhere_and_costs_little_becomes_the_default():
    default, lines = evidence.choose_default(evidence_records(helps_everywhere), ALL_CHEAP)
    assert default == "in_range" and all("eligible" in line for line in lines)
    assert evidence.choose_default(evidence_records(helps_everywhere), {**ALL_CHEAP, "in_range": 1.3})[0] == "disagreement"


def test_a_rule_that_hurts_one_cell_beyond_its_interval_is_not_eligible_and_no_gain_keeps_none():
    def final(label, env_id, seed):
        hurt = label == "InvariantSACSVG-H3-in_range" and env_id == "Walker2d-v4"
        return 100.0 + seed + (-60.0 if hurt else (80.0 if label.endswith("-in_range") else 0.0))

    default, lines = evidence.choose_default(evidence_records(final), ALL_CHEAP)
    assert default is None  # in_range hurt one cell; disagreement gains nothing
    assert "InvariantSACSVG-H3 on Walker2d-v4" in [line for line in lines if "`in_range`" in line][0]


def test_the_default_waits_for_every_seed_and_every_cost():
    records = evidence_records(lambda label, env_id, seed: 100.0 + seed)
    assert evidence.choose_default(records[:-1], ALL_CHEAP)[0] == "not decided"
    assert evidence.choose_default(records, {**ALL_CHEAP, "disagreement": None})[0] == "not decided"


def test_minutes_to_reach_use_the_first_checkpoint_at_the_target():
    record = end_record("SACSVG-H3", "Walker2d-v4", 0, 1000.0, checkpoint_seconds=[60.0 * (i + 1) for i in range(10)])
    assert evidence.minutes_to_reach(record, 300.0) == 3.0  # 100, 200, 300: the third checkpoint
    assert evidence.minutes_to_reach(record, 2000.0) is None
    del record["checkpoint_seconds"]  # a learning-curves record: from its mean rate, 0.01 s per step
    assert evidence.minutes_to_reach(record, 300.0) == 15000 * 0.01 / 60


def test_steps_to_reach_name_the_first_checkpoint_at_the_target_whatever_the_machine():
    slow = end_record("SACSVG-H3", "Walker2d-v4", 0, 1000.0, checkpoint_seconds=[90.0 * (i + 1) for i in range(10)])
    fast = {**slow, "checkpoint_seconds": [60.0 * (i + 1) for i in range(10)]}
    assert evidence.steps_to_reach(slow, 300.0) == evidence.steps_to_reach(fast, 300.0) == 15000
    assert evidence.minutes_to_reach(slow, 300.0) != evidence.minutes_to_reach(fast, 300.0)
    assert evidence.steps_to_reach(slow, 250.0) == 15000  # between checkpoints: the first one at or above it
    assert evidence.steps_to_reach(slow, 2000.0) is None


def test_every_evidence_label_is_the_curves_agent_with_only_its_trust_rule_added():
    for label in evidence.LABELS:
        agent = agents.AGENTS[evidence.AGENT_OF[label]]
        base = agents.AGENTS[evidence.AGENT_OF[label.rsplit("-", 1)[0] if label.endswith(tuple(evidence.RULES)) else label]]
        rule = next((r for r in evidence.RULES if label.endswith(r)), None)
        assert agent.algorithm == base.algorithm
        assert agent.kwargs == ({**base.kwargs, "expansion_trust": rule} if rule else base.kwargs), label
    model = agents.make_agent(evidence.AGENT_OF["InvariantSACSVG-H3-in_range"], "Pendulum-v1", 0)
    assert type(model).__name__ == "InvariantSACSVG" and model.expansion_trust == "in_range"


def test_walker2d_runs_without_a_rule_are_the_learning_curves_records():
    assert evidence.run_path("SACSVG-H3", "Walker2d-v4", 2).parent == evidence.CURVES_RUNS
    assert evidence.run_path("SACSVG-H3-in_range", "Walker2d-v4", 2).parent.name == "evidence"
    assert evidence.run_path("SAC", "HumanoidTruncatedObs-v4", 0).parent.name == "evidence"
    runs = evidence.planned_runs()
    assert len(runs) == len(set(runs)) == 3 * 2 * 7 and [seed for _, _, seed in runs[:14]] == [0] * 14


def test_target_needs_every_env_and_humanoid_at_one_and_a_half_times_sac():
    def final(label, env_id, seed):
        return 100.0 if label == "SAC" else (140.0 if env_id.startswith("Humanoid") else 120.0)

    records = [
        end_record(label, env_id, seed, final(label, env_id, seed))
        for label in ("SAC", *evidence.BASE_AGENTS)
        for env_id in evidence.TARGET_ENVS
        for seed in evidence.SEEDS
    ]
    text = "\n".join(evidence.target_lines(records, None))
    assert "Target: **missed**" in text and "| 1.40 | no (needs 1.5x) |" in text and "| 1.20 | yes (needs 1.0x) |" in text
    assert "not decided" in "\n".join(evidence.target_lines(records[1:], None))


def test_the_late_column_is_the_mean_of_the_last_five_checkpoints_and_the_rules_ignore_it():
    records = [end_record("SAC", "Walker2d-v4", seed, 1000.0) for seed in (0, 1)]  # returns 100, 200, ..., 1000
    assert evidence.late_means(records, "SAC", "Walker2d-v4") == [800.0, 800.0]  # mean of 600 .. 1000
    text = "\n".join(evidence.evidence_lines(records, ALL_CHEAP))
    assert "| SAC | 2 | 1000.0 ± 0.0 | 800.0 ± 0.0 |" in text
    short = dict(records[0], checkpoints=evidence.CHECKPOINTS[:5], returns=records[0]["returns"][:5])
    assert evidence.late_means([short], "SAC", "Walker2d-v4") == []  # a run cut before 50k is not counted
    # the late column is chosen by checkpoint, not by position: with a checkpoint every 2.5k the last five
    # positions are 40k to 50k (mean 900), the late checkpoints 30k, 35k, ..., 50k (mean 800)
    dense = dict(records[0], checkpoints=[2500 * k for k in range(1, 21)], returns=[125.0 * k / 2.5 for k in range(1, 21)])
    assert evidence.late_means([dense], "SAC", "Walker2d-v4") == [800.0]


def test_reruns_wait_for_a_chosen_rule_and_then_cover_both_agents_on_cheetah_and_hopper():
    assert evidence.planned_reruns(None) == [] and evidence.planned_reruns("not decided") == []
    runs = evidence.planned_reruns("in_range")
    assert len(runs) == len(set(runs)) == 2 * 2 * 3 and [seed for _, _, seed in runs[:4]] == [0] * 4
    assert {label for label, _, _ in runs} == {"SACSVG-H3-in_range", "InvariantSACSVG-H3-in_range"}
    assert {env_id for _, env_id, _ in runs} == {"HalfCheetah-v4", "Hopper-v4"}
    assert all(
        evidence.run_path(*run).parent.name == "evidence" and evidence.AGENT_OF[run[0]] in agents.AGENTS for run in runs
    )


def test_the_rerun_stage_trains_nothing_until_a_rule_is_chosen(monkeypatch, capsys):
    planned, parts = [], []
    monkeypatch.setattr(expansion, "run_jobs", lambda jobs, part, write: (planned.extend(jobs), parts.append(part)))
    for default, expected in (("not decided", 0), (None, 0), ("disagreement", 12)):
        planned.clear()
        monkeypatch.setattr(expansion, "decided_default", lambda default=default: default)
        monkeypatch.setattr("sys.argv", ["expansion", "rerun"])
        expansion.main()
        assert len(planned) == expected, default
    assert "not decided yet: nothing to rerun" in capsys.readouterr().out
    assert parts == ["rerun"]  # the progress lines name the stage
    assert all(path.name.startswith(("SACSVG-H3-disagreement__", "InvariantSACSVG-H3-disagreement__")) for path, _ in planned)


def test_a_rerun_env_gets_its_own_section_once_a_rule_ran_there():
    records = [end_record("SAC", "Hopper-v4", 0, 300.0)]
    assert "### Hopper-v4" not in "\n".join(evidence.evidence_lines(records, ALL_CHEAP))
    records.append(end_record("SACSVG-H3-in_range", "Hopper-v4", 0, 900.0))
    text = "\n".join(evidence.evidence_lines(records, ALL_CHEAP))
    assert "### Hopper-v4" in text and "| SACSVG-H3-in_range | 1 | 900.0 |" in text


def test_the_humanoid_verdict_reads_sacsvg_with_the_default_against_sac_on_the_45_d_observation():
    env_id = "HumanoidTruncatedObs-v4"

    def runs(label, final):
        return [end_record(label, env_id, seed, final + seed) for seed in evidence.SEEDS]

    assert evidence.humanoid_verdict(runs("SAC", 300.0), "not decided").startswith("Not decided")
    assert "**switch**" in evidence.humanoid_verdict(runs("SAC", 300.0) + runs("SACSVG-H3", 310.0), None)
    assert "**keep**" in evidence.humanoid_verdict(runs("SAC", 300.0) + runs("SACSVG-H3", 290.0), None)
    with_rule = runs("SAC", 300.0) + runs("SACSVG-H3", 290.0) + runs("SACSVG-H3-in_range", 320.0)
    assert "**switch**" in evidence.humanoid_verdict(with_rule, "in_range")  # the default's agent, not the bare one
    assert evidence.humanoid_verdict(with_rule[:-1], "in_range").startswith("Not decided: 2 seeds")


def test_every_training_stage_names_itself_in_its_progress_line_and_plans_its_own_records(monkeypatch):
    calls = []
    monkeypatch.setattr(expansion, "run_jobs", lambda jobs, part, write: calls.append((part, jobs)))
    for stage in ("diagnose", "causal", "evidence", "cost"):
        monkeypatch.setattr("sys.argv", ["expansion", stage])
        expansion.main()
    assert [part for part, _ in calls] == ["diagnose", "causal", "evidence", "cost"]
    planned = {part: [path for path, _ in jobs] for part, jobs in calls}
    assert len(planned["diagnose"]) == len(expansion.DIAGNOSIS) and len(planned["causal"]) == 3
    assert all(path.parent.name == part for part in ("diagnose", "causal", "cost") for path in planned[part])
    assert len(planned["evidence"]) == len(evidence.planned_runs()) == len(evidence.SEEDS) * len(evidence.ENVS) * 7
    assert {path.parent.name for path in planned["evidence"]} == {"evidence", "curves_runs"}
    record_of = {"diagnose": expansion.diagnosis_record, "causal": expansion.diagnosis_record}
    record_of.update(evidence=evidence.evidence_record, cost=evidence.cost_record)
    assert all(call[0] is record_of[part] for part, jobs in calls for _, call in jobs)  # each stage trains its own record


def no_harm_records(harm: float) -> list[dict]:
    """Every agent with and without in_range on every target env, seeds 0-2; in_range ``harm`` lower on HalfCheetah."""

    def final(label, env_id, seed):
        with_rule = label.endswith("-in_range")
        return 100.0 - (harm if with_rule and env_id == "HalfCheetah-v4" else 0.0) + seed * (2.0 if with_rule else 1.0)

    return [
        end_record(label, env_id, seed, final(label, env_id, seed))
        for agent in evidence.BASE_AGENTS
        for label in (agent, f"{agent}-in_range")
        for env_id in evidence.TARGET_ENVS
        for seed in evidence.SEEDS
    ]


def test_the_no_harm_target_reads_every_env_and_misses_where_the_rule_is_wholly_below():
    text = "\n".join(evidence.no_harm_lines(no_harm_records(50.0), "in_range"))
    assert "| HalfCheetah-v4 | SACSVG-H3 | -49.0 (" in text and text.count("| no |") == 2 and text.count("| yes |") == 6
    assert "Target: **missed**" in text
    assert "Target: **met**" in "\n".join(evidence.no_harm_lines(no_harm_records(0.0), "in_range"))
    below_within = "\n".join(evidence.no_harm_lines(no_harm_records(2.0), "in_range"))  # mean -1, interval across 0
    assert "| HalfCheetah-v4 | SACSVG-H3 | -1.0 (" in below_within and "Target: **met**" in below_within
    partial = [r for r in no_harm_records(0.0) if not (r["env"] == "Hopper-v4" and r["seed"] == 2)]
    assert "Target: **not decided**" in "\n".join(evidence.no_harm_lines(partial, "in_range"))
    assert evidence.no_harm_lines(no_harm_records(50.0), None) == []


def test_the_control_runs_without_the_rule_apart_from_the_curves_records_and_no_target_reads_them(monkeypatch):
    runs = evidence.planned_controls()
    assert len(runs) == len(set(runs)) == 2 * 3 * 3 and [seed for _, _, seed in runs[:3]] == [0, 0, 0]
    assert [label for label, _, _ in runs] == ["SACSVG-H3"] * 9 + ["SAC"] * 9  # SAC after the runs already started
    assert [(env_id, seed) for _, env_id, seed in runs[9:12]] == [("Walker2d-v4", seed) for seed in evidence.SEEDS]
    assert {env_id for _, env_id, _ in runs} == {"HalfCheetah-v4", "Hopper-v4", "Walker2d-v4"}
    assert all(evidence.control_path(*run).parent.name == "control" for run in runs)
    assert agents.AGENTS[evidence.AGENT_OF["SACSVG-H3"]].kwargs["expansion_trust"] is None  # trained without a rule
    assert evidence.AGENT_OF["SAC"] == "SAC-small"  # the curves' SAC, 2 x 128
    calls = []
    monkeypatch.setattr(expansion, "run_jobs", lambda jobs, part, write: calls.append((part, jobs)))
    monkeypatch.setattr("sys.argv", ["expansion", "control"])
    expansion.main()
    assert calls[0][0] == "control" and [path for path, _ in calls[0][1]] == [evidence.control_path(*run) for run in runs]
    assert all(job[0] is evidence.evidence_record for _, job in calls[0][1])

    records = no_harm_records(20.0)  # the curves' SACSVG-H3 at 100-102; in_range at 80-84 on HalfCheetah, 100-104 else
    for record in records:  # every column differs between envs, so a row that reads another env's runs fails
        if record["algorithm"] == "SACSVG-H3" and record["env"] == "Hopper-v4":
            record["returns"] = [value + 10.0 for value in record["returns"]]
    controls = [end_record("SACSVG-H3", "HalfCheetah-v4", seed, 50.0 + seed) for seed in (0, 1)]
    controls += [end_record("SACSVG-H3", "Hopper-v4", seed, 70.0 + 2 * seed) for seed in (0, 1)]
    text = "\n".join(evidence.control_lines(controls, records, "in_range"))
    rows = [line for line in text.splitlines() if line.startswith("| ") and "SACSVG-H3" in line]
    assert rows == [  # against the control, not the curves
        "| HalfCheetah-v4 | SACSVG-H3 | 101.0 ± 0.6 (100, 101, 102) | 50.5 ± 0.5 (50, 51) | 82.0 ± 1.2 (80, 82, 84) | "
        + evidence.format_difference(evidence.welch_difference([80.0, 82.0, 84.0], [50.0, 51.0]))
        + " |",
        "| Hopper-v4 | SACSVG-H3 | 111.0 ± 0.6 (110, 111, 112) | 71.0 ± 1.0 (70, 72) | 102.0 ± 1.2 (100, 102, 104) | "
        + evidence.format_difference(evidence.welch_difference([100.0, 102.0, 104.0], [70.0, 72.0]))
        + " |",
    ]
    assert "| +31.5 (" in rows[0] and "| +31.0 (" in rows[1]
    assert "| Walker2d-v4 |" not in text  # no control record there
    lone = "\n".join(evidence.control_lines(controls[:1], records, "in_range"))
    assert "| 50.0 (50) |" in lone and lone.rstrip().endswith("| - |")  # one control seed: no interval yet
    assert evidence.control_lines(controls, records, None) == [] and evidence.control_lines([], records, "in_range") == []

    # in the report, after the targets, which read the records alone
    def final(label, env_id, seed):
        return 100.0 + seed + (50.0 if label.endswith("-in_range") else 0.0)

    decided = evidence_records(final) + records
    without, beside = (evidence.evidence_lines(decided, ALL_CHEAP, extra) for extra in (None, controls))
    assert beside[: len(without)] == without and "### Control" in beside[len(without)]


def test_the_rule_is_applied_again_on_the_control_once_a_control_cell_of_the_evidence_envs_is_complete():
    records = evidence_records(helps_everywhere)  # the rule picks in_range
    assert evidence.choose_default(records, ALL_CHEAP)[0] == "in_range"

    def control(env_id, value, seeds=evidence.SEEDS):
        return [end_record("SACSVG-H3", env_id, seed, value + seed) for seed in seeds]

    assert evidence.control_verdict_lines(control("Walker2d-v4", 400.0, [0, 1]), records, ALL_CHEAP) == []  # 2 seeds
    assert evidence.control_verdict_lines(control("HalfCheetah-v4", 400.0), records, ALL_CHEAP) == []  # not an evidence env
    same = "\n".join(evidence.control_verdict_lines(control("Walker2d-v4", 100.0), records, ALL_CHEAP))
    assert "for SACSVG-H3 on Walker2d-v4 (" in same and "It would give: **in_range**." in same  # the curves' values again
    # without the rule the control reached 400 on Walker2d: both rules fall wholly below it there, so neither is eligible
    above = "\n".join(evidence.control_verdict_lines(control("Walker2d-v4", 400.0), records, ALL_CHEAP))
    assert "It would give: **None**." in above and above.count("SACSVG-H3 on Walker2d-v4") == 3
    text = "\n".join(evidence.evidence_lines(records, ALL_CHEAP, control("Walker2d-v4", 400.0)))
    assert "Default: **in_range**." in text and text.index("### Control") < text.index("### The default's rule on the control")


def test_each_control_agent_is_swapped_and_shown_apart(monkeypatch):
    # one agent's complete control must not carry another agent's runs, or a short control, into the rule
    monkeypatch.setattr(evidence, "CONTROL_AGENTS", ["SACSVG-H3", "InvariantSACSVG-H3"])
    records = evidence_records(helps_everywhere)
    controls = [end_record("SACSVG-H3", "Walker2d-v4", seed, 400.0 + seed) for seed in evidence.SEEDS]
    controls += [end_record("InvariantSACSVG-H3", "Walker2d-v4", seed, 900.0 + seed) for seed in (0, 1)]
    swapped, cells = evidence.with_controls(records, controls)
    assert cells == ["SACSVG-H3 on Walker2d-v4"]
    assert evidence.returns_at_end(swapped, "SACSVG-H3", "Walker2d-v4") == [400.0, 401.0, 402.0]
    assert evidence.returns_at_end(swapped, "InvariantSACSVG-H3", "Walker2d-v4") == [100.0, 101.0, 102.0]  # 2 seeds: kept
    assert [r for r in swapped if r["env"] != "Walker2d-v4"] == [r for r in records if r["env"] != "Walker2d-v4"]
    rows = [line for line in evidence.control_lines(controls, records, "in_range") if line.startswith("| Walker2d-v4 |")]
    assert [row.split(" | ")[1] for row in rows] == ["SACSVG-H3", "InvariantSACSVG-H3"]
    assert "| 401.0 ± 0.6 (400, 401, 402) |" in rows[0] and "| 900.5 ± 0.5 (900, 901) |" in rows[1]
    assert "| 151.0 ± 0.6 (150, 151, 152) |" in rows[1]  # InvariantSACSVG-H3's own runs with the rule
    said = next(line for line in evidence.control_verdict_lines(controls, records, ALL_CHEAP) if line.startswith("The same"))
    assert "for SACSVG-H3 on Walker2d-v4 (" in said and "InvariantSACSVG-H3" not in said


def test_the_targets_are_read_again_on_the_control_where_its_cells_are_complete():
    records = no_harm_records(60.0)  # in_range 40-44 on HalfCheetah against 100-102 without: wholly below
    records += [end_record("SAC", env_id, seed, 90.0 + seed) for env_id in evidence.TARGET_ENVS for seed in evidence.SEEDS]
    assert "Target: **missed**" in "\n".join(evidence.no_harm_lines(records, "in_range"))
    controls = [end_record("SACSVG-H3", "HalfCheetah-v4", seed, 40.0 + seed) for seed in evidence.SEEDS]
    controls += [end_record("SAC", "HalfCheetah-v4", seed, 30.0 + seed) for seed in evidence.SEEDS]
    controls += [end_record("SAC", "Hopper-v4", seed, 500.0 + seed) for seed in (0, 1)]  # 2 seeds: the curves' SAC stays
    text = "\n".join(evidence.control_target_lines(controls, records, "in_range"))
    assert "for SACSVG-H3 on HalfCheetah-v4, SAC on HalfCheetah-v4, so" in text
    assert "| HalfCheetah-v4 | SACSVG-H3 | +1.0 (" in text  # with it minus the control, not the curves' -59.0
    assert "| HalfCheetah-v4 | SACSVG-H3-in_range | 42.0 ± 1.2 | 31.0 ± 0.6 | 1.35 | yes" in text  # over the control's SAC
    assert "| Hopper-v4 | SACSVG-H3-in_range | 102.0 ± 1.2 | 91.0 ± 0.6 | 1.12 | yes" in text  # the curves' SAC
    assert "| HalfCheetah-v4 | InvariantSACSVG-H3 | -59.0 (" in text  # no control of it: the curves' runs stay
    assert "Target: **" not in text and text.count("On the control: **missed**") == 2  # Humanoid's 1.12x; that cell
    assert text.count("#### Target on the control:") == 2
    rows = [line for line in evidence.control_lines(controls, records, "in_range") if "| SAC |" in line]
    assert rows[0].startswith("| HalfCheetah-v4 | SAC | 91.0 ± 0.6 (90, 91, 92) | 31.0 ± 0.6 (30, 31, 32) | - | - |")
    assert evidence.control_target_lines(controls[-2:], records, "in_range") == []  # no complete cell
    assert evidence.control_target_lines(controls, records, None) == []
    decided = evidence_records(helps_everywhere) + records  # the evidence decides in_range; the report ends with these
    full = "\n".join(evidence.evidence_lines(decided, ALL_CHEAP, controls))
    assert "Default: **in_range**." in full and full.index("### Control:") < full.index("### The targets on the control")
