"""
The research shelf (issue 41): the core registries list what a user should pick; the options that lost and the
controls live in ``sb3_invariant_mbrl.research``, load on first use of their names, and keep their old import paths.
"""

import json
import pickle
import subprocess
import sys

import pytest

from sb3_invariant_mbrl import SACSVG
from sb3_invariant_mbrl.algorithms.expansion_trust import EXPANSION_TRUST
from sb3_invariant_mbrl.registry import Registry
from sb3_invariant_mbrl.trainers import TRAINERS, make_trainer
from sb3_invariant_mbrl.trainers.critics import CRITIC_UPDATES
from sb3_invariant_mbrl.trainers.discovery import DISCOVERY_RULES
from tests.conftest import tiny_sac_svg_kwargs

REGISTRIES = {"model_trainer": TRAINERS, "expansion_trust": EXPANSION_TRUST, "discovery": DISCOVERY_RULES}
REGISTRIES["critic_update"] = CRITIC_UPDATES
CORE = {
    "model_trainer": ["causal", "factored", "invariant", "mle"],
    "expansion_trust": ["in_range"],
    "discovery": ["dense", "drop_test"],
    "critic_update": ["literal"],
}
RESEARCH = {
    "model_trainer": ["invariant_literal", "invariant_living"],
    "expansion_trust": ["disagreement", "error"],
    "discovery": ["drop", "gated", "oracle"],
    "critic_update": ["ema", "frozen", "relic"],
}

FRESH_IMPORT = """
import json, sys
import sb3_invariant_mbrl
from sb3_invariant_mbrl.algorithms.expansion_trust import EXPANSION_TRUST
from sb3_invariant_mbrl.trainers import TRAINERS
from sb3_invariant_mbrl.trainers.critics import CRITIC_UPDATES
from sb3_invariant_mbrl.trainers.discovery import DISCOVERY_RULES
before = [name for name in sys.modules if ".research" in name]
listed = {kind: sorted(registry) for kind, registry in
          dict(model_trainer=TRAINERS, expansion_trust=EXPANSION_TRUST, discovery=DISCOVERY_RULES,
               critic_update=CRITIC_UPDATES).items()}
trainer = TRAINERS["invariant_living"]
print(json.dumps(dict(before=before, listed=listed, loaded=trainer.__module__,
                      after="sb3_invariant_mbrl.research" in sys.modules, still=sorted(TRAINERS))))
"""


def test_a_newcomer_sees_the_core_and_a_research_name_loads_the_shelf_on_first_use():
    result = subprocess.run([sys.executable, "-c", FRESH_IMPORT], capture_output=True, text=True, check=True)
    seen = json.loads(result.stdout.strip().splitlines()[-1])
    assert seen["before"] == []  # `import sb3_invariant_mbrl` does not import the shelf
    assert seen["listed"] == CORE
    assert seen["loaded"] == "sb3_invariant_mbrl.research.trainers" and seen["after"]
    assert seen["still"] == CORE["model_trainer"]  # loading the shelf does not add it to the listing


@pytest.mark.parametrize("kind", sorted(REGISTRIES))
def test_every_research_name_still_resolves_and_none_is_listed(kind):
    registry: Registry = REGISTRIES[kind]
    assert sorted(registry) == CORE[kind] and registry.research_names() == RESEARCH[kind]
    for name in RESEARCH[kind]:
        assert name in registry and registry.is_research(name)
        assert registry[name].__module__.startswith("sb3_invariant_mbrl.research."), name
    assert registry.all_names() == sorted(CORE[kind] + RESEARCH[kind])
    assert "nosuch" not in registry
    with pytest.raises(KeyError):
        registry["nosuch"]


def test_research_options_run_under_their_old_names():
    model = SACSVG(
        "Pendulum-v1",
        **tiny_sac_svg_kwargs(
            model_trainer="invariant_living", expansion_trust="disagreement", model_trainer_kwargs=dict(variables=2)
        ),
    )
    model.learn(120)
    assert type(model.model_trainer).__name__ == "LivingInvariantModelTrainer"
    assert type(model.expansion_trust_rule).__name__ == "DisagreementTrust"
    causal = make_trainer("causal", discovery="gated", warmup_updates=5, discovery_kwargs=dict(dense_updates=2))
    assert type(causal).__name__ == "CausalModelTrainer" and causal.discovery_name == "gated"
    invariant = make_trainer("invariant", critic_update="frozen")
    assert invariant.critic_update == "frozen"


@pytest.mark.parametrize(
    "make, message",
    [
        (
            lambda: make_trainer("nosuch"),
            r"Unknown model_trainer 'nosuch'. Available: \['causal', 'factored', 'invariant', 'mle'\]",
        ),
        (lambda: SACSVG("Pendulum-v1", expansion_trust="steve"), r"Available: \['in_range'\] or None"),
        (
            lambda: make_trainer("causal", discovery="nosuch"),
            r"use one of \['dense', 'drop_test'\] \(research options \['drop'",
        ),
        (lambda: make_trainer("invariant", critic_update="nosuch"), r"Unknown critic_update 'nosuch'. Available: \['lit"),
    ],
)
def test_an_unknown_name_lists_the_core_and_says_where_the_research_options_live(make, message):
    with pytest.raises(ValueError, match=message) as error:
        make()
    assert "sb3_invariant_mbrl.research" in str(error.value) and "\n" not in str(error.value)


FRESH_CORE_IMPORT = """
import json, sys
import sb3_invariant_mbrl
from sb3_invariant_mbrl.trainers import TRAINERS, make_trainer
from sb3_invariant_mbrl.trainers.discovery import DISCOVERY_RULES
trainer = make_trainer("factored")
trainer.setup(3, 1)
print(json.dumps(dict(trainers=sorted(TRAINERS), rules=sorted(DISCOVERY_RULES), module=type(trainer).__module__,
                      rule=type(trainer.discovery).__module__, all_edges=bool(trainer.parent_mask().all()),
                      research=[name for name in sys.modules if ".research" in name])))
"""


def test_the_dense_factored_model_is_a_core_trainer_that_never_loads_the_shelf():
    result = subprocess.run([sys.executable, "-c", FRESH_CORE_IMPORT], capture_output=True, text=True, check=True)
    seen = json.loads(result.stdout.strip().splitlines()[-1])
    assert "factored" in seen["trainers"] and "dense" in seen["rules"]  # listed with the core
    assert seen["module"] == "sb3_invariant_mbrl.trainers.causal" and seen["all_edges"]
    assert seen["rule"] == "sb3_invariant_mbrl.trainers.discovery"
    assert seen["research"] == []  # building and setting it up imported nothing of the shelf


def test_old_import_paths_and_pickled_classes_still_find_the_moved_names():
    from sb3_invariant_mbrl.research import critics, discovery, expansion_trust, trainers
    from sb3_invariant_mbrl.trainers import FactoredModelTrainer, LivingInvariantModelTrainer
    from sb3_invariant_mbrl.trainers.discovery import DenseDiscovery, GatedDiscovery
    from sb3_invariant_mbrl.trainers.invariant import LITERAL_OPTIONS

    assert LivingInvariantModelTrainer is trainers.LivingInvariantModelTrainer
    assert GatedDiscovery is discovery.GatedDiscovery and LITERAL_OPTIONS is trainers.LITERAL_OPTIONS
    # the dense factored model went to the shelf and came back to the core: its shelf paths still find it
    assert trainers.FactoredModelTrainer is FactoredModelTrainer and discovery.DenseDiscovery is DenseDiscovery
    assert FactoredModelTrainer.__module__ == "sb3_invariant_mbrl.trainers.causal"
    # a save file whose model_trainer was a class names it at its old path: pickle's GLOBAL opcode, as written then
    for module, name, new in [
        ("sb3_invariant_mbrl.trainers.invariant", "LiteralInvariantModelTrainer", trainers.LiteralInvariantModelTrainer),
        ("sb3_invariant_mbrl.trainers.causal", "FactoredModelTrainer", FactoredModelTrainer),
        ("sb3_invariant_mbrl.trainers", "FactoredModelTrainer", FactoredModelTrainer),
        ("sb3_invariant_mbrl.research.trainers", "FactoredModelTrainer", FactoredModelTrainer),
        ("sb3_invariant_mbrl.research.discovery", "DenseDiscovery", DenseDiscovery),
        ("sb3_invariant_mbrl.trainers.critics", "EMACritic", critics.EMACritic),
        ("sb3_invariant_mbrl.algorithms.expansion_trust", "ModelErrorTrust", expansion_trust.ModelErrorTrust),
    ]:
        assert pickle.loads(f"c{module}\n{name}\n.".encode()) is new
    with pytest.raises(AttributeError, match="has no attribute 'Nothing'"):
        from sb3_invariant_mbrl.trainers import invariant

        invariant.Nothing  # noqa: B018


def test_the_tuner_searches_every_trust_rule_in_the_order_stored_studies_have():
    from sb3_invariant_mbrl.zoo.hyperparams_opt import TRUST_RULES

    assert set(TRUST_RULES) == {"none", *EXPANSION_TRUST.all_names()}
    assert TRUST_RULES == ("none", "disagreement", "in_range", "error")  # optuna resumes only the same choices
