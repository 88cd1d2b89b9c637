"""Save/load carries every network, optimizer and normalizer: identical predictions, training continues."""

import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sb3_contrib import TQC
from stable_baselines3 import SAC

from sb3_invariant_mbrl import SACSVG, TQCSVG, InvariantTQCSVG
from sb3_invariant_mbrl.algorithms.save_files import SaveFileError
from tests.conftest import tiny_sac_svg_kwargs


def state_equal(first: dict, second: dict) -> bool:
    """Deep equality of (possibly nested) state dicts."""
    if isinstance(first, dict):
        return first.keys() == second.keys() and all(state_equal(first[k], second[k]) for k in first)
    if isinstance(first, (list, tuple)):
        return len(first) == len(second) and all(state_equal(a, b) for a, b in zip(first, second))
    if isinstance(first, th.Tensor):
        return th.equal(first, second)
    return first == second


def test_save_load_round_trip_gives_identical_predictions_and_training_continues(tmp_path):
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs()).learn(250)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = SACSVG.load(tmp_path / "model.zip", env=gym.make("Pendulum-v1"), device="cpu")
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")

    observations = np.random.default_rng(0).uniform(-1, 1, size=(8, 3)).astype(np.float32)
    np.testing.assert_array_equal(
        model.predict(observations, deterministic=True)[0], loaded.predict(observations, deterministic=True)[0]
    )
    saved = model.get_parameters()
    assert set(saved["world_model"]) == {"normalizer", "trainer", "reward_model", "termination_model", "head_optimizer"}
    for name in ("world_model", "policy", "actor.optimizer"):
        assert name in saved, name
        assert state_equal(saved[name], loaded.get_parameters()[name]), name
    x0 = th.as_tensor(observations)
    actions = th.zeros(3, 8, 1)
    np.testing.assert_array_equal(
        model.model_trainer.rollout_model.rollout(x0, 3, actions=actions).states.detach().numpy(),
        loaded.model_trainer.rollout_model.rollout(x0, 3, actions=actions).states.detach().numpy(),
    )
    assert loaded.replay_buffer.pos == model.replay_buffer.pos
    assert loaded.log_ent_coef.item() == model.log_ent_coef.item()

    loaded.learn(100, reset_num_timesteps=False)
    assert loaded.num_timesteps == 350
    assert not state_equal(model.model_trainer.state_dict(), loaded.model_trainer.state_dict()), (
        "the loaded model kept training"
    )


def test_horizon_0_model_saves_and_loads_without_world_model(tmp_path):
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(horizon=0)).learn(150)
    model.save(tmp_path / "sac.zip")
    loaded = SACSVG.load(tmp_path / "sac.zip")
    assert loaded.horizon == 0 and loaded.model_trainer is None and loaded.world_model is None
    assert set(model.get_parameters()) >= {"obs_normalizer"} and "world_model" not in model.get_parameters()
    assert state_equal(model.get_parameters()["obs_normalizer"], loaded.get_parameters()["obs_normalizer"])
    obs = np.zeros(3, dtype=np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


# ---------------------------------------------------------------- files of other algorithms, damaged files


def _rewrite_data(source, target, edit) -> None:
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w") as copy:
        for name in original.namelist():
            content = original.read(name)
            copy.writestr(name, edit(content) if name == "data" else content)


@pytest.mark.parametrize(
    "save, load_class, message",
    [
        (
            lambda path: TQCSVG("Pendulum-v1", **tiny_sac_svg_kwargs()).save(path),
            SACSVG,
            r"is a TQCSVG file \(a world model with TQC critics\), which SACSVG.load cannot read: load it with TQCSVG.load",
        ),
        (
            lambda path: SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs()).save(path),
            InvariantTQCSVG,
            r"is a SACSVG file .*load it with SACSVG.load \(or InvariantSACSVG.load\)",
        ),
        (
            lambda path: SAC("MlpPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs=dict(net_arch=[8])).save(path),
            SACSVG,
            r"is a plain SB3 SAC file \(no world model\).*load it with stable_baselines3.SAC.load",
        ),
        (
            lambda path: TQC("MlpPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs=dict(net_arch=[8])).save(path),
            TQCSVG,
            r"is a plain sb3-contrib TQC file .*load it with sb3_contrib.TQC.load",
        ),
    ],
)
def test_a_file_of_another_algorithm_is_named_with_its_loader(tmp_path, save, load_class, message):
    save(tmp_path / "model.zip")
    with pytest.raises(SaveFileError, match=message):
        load_class.load(tmp_path / "model.zip")
    with pytest.raises(SaveFileError, match=message):  # SB3's suffix-less path, and an open stream
        load_class.load(tmp_path / "model")
    with open(tmp_path / "model.zip", "rb") as stream, pytest.raises(SaveFileError, match=message):
        load_class.load(stream)


def test_a_damaged_data_entry_is_reported_as_a_damaged_file(tmp_path):
    SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs()).save(tmp_path / "model.zip")
    _rewrite_data(tmp_path / "model.zip", tmp_path / "cut.zip", lambda content: content[: len(content) // 2])
    with pytest.raises(SaveFileError, match=r"cut.zip is not a readable save file: its 'data' entry is not valid JSON"):
        SACSVG.load(tmp_path / "cut.zip")


def test_the_check_leaves_a_stream_where_it_was_and_the_right_class_loads(tmp_path):
    model = TQCSVG("Pendulum-v1", **tiny_sac_svg_kwargs())
    model.save(tmp_path / "model.zip")
    observations = np.zeros((2, 3), dtype=np.float32)
    with open(tmp_path / "model.zip", "rb") as stream:
        loaded = InvariantTQCSVG.load(stream)
    np.testing.assert_array_equal(
        model.predict(observations, deterministic=True)[0], loaded.predict(observations, deterministic=True)[0]
    )


@pytest.fixture(scope="module")
def causal_file(tmp_path_factory):
    """A SACSVG file whose world model is fit by the causal trainer (its warm-up length in model_trainer_kwargs)."""
    path = tmp_path_factory.mktemp("causal") / "causal.zip"
    SACSVG("Pendulum-v1", model_trainer="causal", **tiny_sac_svg_kwargs(model_trainer_kwargs=dict(warmup_updates=20))).save(
        path
    )
    return path


def _without(entry: str):
    import json

    def edit(content: bytes) -> bytes:
        data = json.loads(content)
        del data[entry]
        return json.dumps(data).encode()

    return edit


@pytest.mark.parametrize("entry", ["model_trainer_spec", "model_trainer_kwargs", "dynamics_kwargs"])
def test_a_file_without_a_world_model_setting_is_refused_naming_it(tmp_path, causal_file, entry):
    _rewrite_data(causal_file, tmp_path / "cut.zip", _without(entry))
    with pytest.raises(SaveFileError, match=rf"cut.zip is a damaged SACSVG file: its 'data' entry lacks \['{entry}'\]"):
        SACSVG.load(tmp_path / "cut.zip")


def test_a_file_without_its_world_model_weights_is_refused_in_one_line(tmp_path, causal_file):
    # issue 42's leftover: SB3's own load() said only "Names of parameters do not match"
    with zipfile.ZipFile(causal_file) as original, zipfile.ZipFile(tmp_path / "cut.zip", "w") as copy:
        for name in original.namelist():
            if name != "world_model.pth":
                copy.writestr(name, original.read(name))
    with pytest.raises(SaveFileError, match=r"cut.zip is a damaged SACSVG file: it has no world_model.pth entry") as error:
        SACSVG.load(tmp_path / "cut.zip")
    assert "\n" not in str(error.value)


def test_plain_sac_at_horizon_0_and_the_legacy_entries_need_no_world_model_entry(tmp_path):
    SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(horizon=0)).save(tmp_path / "h0.zip")
    assert SACSVG.load(tmp_path / "h0.zip").world_model is None
    legacy = Path(__file__).parent / "data" / "sacsvg_legacy.zip"  # model_trainer.pth, before world_model.pth
    assert SACSVG.load(legacy).world_model is not None


@pytest.mark.parametrize(
    ("overrides", "error", "message"),
    [
        (
            dict(model_trainer="mle"),
            TypeError,
            r"model_trainer='mle' cannot be built with model_trainer_kwargs \['warmup_updates'\]: .* load\(\) was given "
            r"model_trainer: the saved world model fits only the trainer it was saved with \(model_trainer='causal'",
        ),
        (
            dict(model_trainer="mle", model_trainer_kwargs={}),
            ValueError,
            r"MLEModelTrainer state has parts \['discovery', 'discovery_rule', 'model', 'optimizer'\], expected "
            r"\['model', 'optimizer'\]",
        ),
        (
            dict(model_trainer_kwargs=dict(discovery="gated")),
            ValueError,
            r"This causal trainer state was saved with discovery='drop_test', not 'gated': build the trainer with "
            r"discovery='drop_test' to load it\. load\(\) was given model_trainer_kwargs",
        ),
    ],
)
def test_load_with_a_trainer_that_does_not_fit_the_file_says_why_in_one_line(causal_file, overrides, error, message):
    with pytest.raises(error, match=message) as raised:
        SACSVG.load(causal_file, **overrides)
    assert "\n" not in str(raised.value)


def test_an_invariant_variant_warns_when_the_file_has_another_trainer(causal_file, recwarn):
    from sb3_invariant_mbrl import InvariantSACSVG
    from sb3_invariant_mbrl.trainers import CausalModelTrainer

    with pytest.warns(UserWarning, match="InvariantSACSVG.load: this file's world model is fit by CausalModelTrainer"):
        loaded = InvariantSACSVG.load(causal_file)
    assert isinstance(loaded.model_trainer, CausalModelTrainer)
    recwarn.clear()
    SACSVG.load(causal_file)  # the plain class takes every trainer
    assert not [w for w in recwarn if "world model is fit by" in str(w.message)]
