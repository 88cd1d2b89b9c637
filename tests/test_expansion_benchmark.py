"""benchmarks/expansion.py: every diagnosis run is planned once, and the tables show what its record holds."""

from benchmarks import agents, expansion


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
    assert "| SACSVG-H3 | 5k | 12.0 | - | - | 0.5 | - | - | - | - |" in text
    assert "| SACSVG-H3 | 10k | 345.6 | 0.0123 | - | 0.25 | - | - | - | - |" in text
    assert "SACSVG-H3 10" in text  # minutes of training
