"""Files saved before the world model was one object (``tests/data/*_legacy.zip``) load, predict as then, and train on."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_invariant_mbrl import SACSVG, TQCSVG
from tests.data.make_legacy_saves import MODEL_ACTIONS, OBSERVATIONS

DATA = Path(__file__).parent / "data"
RECORD = json.loads((DATA / "legacy_saves.json").read_text())


@pytest.mark.parametrize("cls", [SACSVG, TQCSVG], ids=lambda cls: cls.__name__)
def test_a_file_of_the_old_layout_loads_predicts_as_then_and_learns_on(cls):
    record = RECORD[cls.__name__]
    with (DATA / record["file"]).open("rb") as file:  # the file itself stays as committed
        model = cls.load(file, env=gym.make("Pendulum-v1"), device="cpu")
    assert model.num_timesteps == record["num_timesteps"]
    # the file predates expansion_trust: it trained with SAC-SVG's expansion, not the presets' rule of today
    assert model.expansion_trust is None and model.expansion_trust_rule is None
    observations = np.asarray(OBSERVATIONS, dtype=np.float32)
    np.testing.assert_allclose(model.predict(observations, deterministic=True)[0], record["actions"], rtol=1e-5, atol=1e-6)
    # every part of the world model came back: normalizer, dynamics, reward and termination heads
    world_model, actions = model.world_model, th.as_tensor(MODEL_ACTIONS)
    with th.no_grad():
        states = world_model.normalize(th.as_tensor(observations))
        predicted = world_model.dynamics.rollout(states, 2, actions=actions).states
        np.testing.assert_allclose(predicted.numpy(), record["model_states"], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(world_model.reward(states, actions[0]).numpy(), record["rewards"], rtol=1e-5, atol=1e-5)
        logits = world_model.termination_model(states, actions[0]).numpy()
        np.testing.assert_allclose(logits, record["termination_logits"], rtol=1e-5, atol=1e-5)
    assert world_model.head_optimizer.state, "the heads' Adam state came back too"

    before = [p.detach().clone() for p in world_model.dynamics.parameters()]
    model.learn(60, reset_num_timesteps=False)
    assert model.num_timesteps == record["num_timesteps"] + 60
    assert any(not th.equal(a, b) for a, b in zip(before, world_model.dynamics.parameters())), "the world model trains on"
    assert np.isfinite(model.logger.name_to_value["train/model_loss"])
