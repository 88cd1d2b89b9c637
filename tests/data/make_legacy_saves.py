"""
Make the save files of ``tests/test_legacy_saves.py``: a tiny SACSVG and a tiny TQCSVG saved in the layout of
their time, with what they predicted then, so that a later version of the package can check it still loads them.

The committed files were made at commit da9c86bfb3ddedb9b2e33830a1a385d4649ecf78 (before the world model became
one ``WorldModel`` object; the files keep ``obs_normalizer``, ``model_trainer``, ``reward_model``,
``termination_model`` and ``head_optimizer`` as separate entries), from the repository root, with

    OMP_NUM_THREADS=1 python tests/data/make_legacy_saves.py

Do not rerun it to refresh the files: a rerun writes today's layout, which is not what the test is for.
"""

import json
import pathlib

import numpy as np
import torch as th

from sb3_invariant_mbrl import SACSVG, TQCSVG

HERE = pathlib.Path(__file__).parent

#: Sizes and schedule of both files: tiny networks, value expansion on after 150 of 300 steps.
SETTINGS = dict(
    horizon=2,
    policy_kwargs=dict(net_arch=[16, 16]),
    dynamics_kwargs=dict(encoder_hidden=(16,), latent_dim=16, gru_hidden=16, gru_layers=1),
    reward_net_arch=[16],
    termination_net_arch=[16],
    batch_size=32,
    model_batch_size=16,
    model_gradient_steps=1,
    learning_starts=100,
    value_expansion_starts=150,
    buffer_size=1000,
    seed=0,
    device="cpu",
)
STEPS = 300
#: The fixed inputs the recorded predictions are made on (Pendulum-v1: cos, sin, angular velocity).
OBSERVATIONS = [[1.0, 0.0, 0.0], [0.6, -0.8, 1.5], [-0.28, 0.96, -4.0], [0.0, -1.0, 7.5]]
MODEL_ACTIONS = [[[0.5], [-0.25], [1.0], [0.0]], [[-1.0], [0.75], [0.1], [-0.3]]]  # (2 steps, 4 states, 1)


def predictions(model) -> dict:
    """
    What the tests compare: deterministic actions, the world model's normalised 2-step open-loop states, and the
    reward and termination heads' outputs (reward, termination logit) at the first states and actions.
    """
    observations = np.asarray(OBSERVATIONS, dtype=np.float32)
    actions, _ = model.predict(observations, deterministic=True)
    normalizer, trainer = model.obs_normalizer, model.model_trainer
    with th.no_grad():
        x0 = normalizer.normalize(th.as_tensor(observations))
        model_actions = th.as_tensor(MODEL_ACTIONS)
        states = trainer.rollout_model.rollout(x0, 2, actions=model_actions).states
        rewards = model.reward_model(x0, model_actions[0])
        logits = model.termination_model(x0, model_actions[0])
    return {
        "actions": actions.tolist(),
        "model_states": states.tolist(),
        "rewards": rewards.tolist(),
        "termination_logits": logits.tolist(),
    }


def main() -> None:
    th.set_num_threads(1)
    record = {}
    for cls in (SACSVG, TQCSVG):
        extra = {"policy_kwargs": dict(net_arch=[16, 16], n_quantiles=5)} if cls is TQCSVG else {}
        model = cls("Pendulum-v1", **{**SETTINGS, **extra}).learn(STEPS)
        name = f"{cls.__name__.lower()}_legacy.zip"
        model.save(HERE / name)
        record[cls.__name__] = {"file": name, "num_timesteps": model.num_timesteps, **predictions(model)}
    (HERE / "legacy_saves.json").write_text(json.dumps(record) + "\n")


if __name__ == "__main__":
    main()
