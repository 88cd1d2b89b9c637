"""The invariant trainer's batched pass of both models is the two one-model steps, computed together."""

import copy
import itertools

import numpy as np
import pytest
import torch as th

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.trainers import InvariantModelTrainer
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics
from sb3_invariant_mbrl.world_model.stacked import StackedDynamics, StackedMLP

SIZES = dict(encoder_hidden=(16,), latent_dim=16, gru_hidden=16, gru_layers=1)
OBS_DIM, ACTION_DIM, BATCH, HORIZON = 5, 2, 16, 3


#: The devices each equivalence test runs on: a CUDA variant, marked, runs where a GPU is (benchmarks/gpu_check.py).
DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.cuda)]
#: How far the batched and the sequential steps may end apart: the GPU's kernels sum in other orders.
PARAMETER_TOLERANCE = {"cpu": 1e-6, "cuda": 1e-5}


def random_windows(generator: th.Generator, device: str = "cpu") -> TransitionWindows:
    """Random windows, drawn on the CPU (the same numbers on every device), then moved to ``device``."""
    tensors = (
        th.randn(HORIZON + 1, BATCH, OBS_DIM, generator=generator),
        th.rand(HORIZON, BATCH, ACTION_DIM, generator=generator) * 2 - 1,
        th.zeros(HORIZON, BATCH),
        th.zeros(HORIZON, BATCH),
    )
    return TransitionWindows(*(tensor.to(device) for tensor in tensors))


def max_difference(module_1: th.nn.Module, module_2: th.nn.Module) -> float:
    return max((p - q).abs().max().item() for p, q in zip(module_1.parameters(), module_2.parameters()))


@pytest.mark.parametrize(
    "sizes", [SIZES, dict(encoder_hidden=(16, 8), latent_dim=8, gru_hidden=12, gru_layers=2, decoder_hidden=(8,))]
)
@pytest.mark.parametrize("detach_feedback", [True, False])
def test_stacked_rollout_and_gradients_equal_each_models_own(sizes, detach_feedback):
    th.manual_seed(0)
    models = [RecurrentDynamics(OBS_DIM, ACTION_DIM, **sizes) for _ in range(2)]
    x0, actions = th.randn(2, BATCH, OBS_DIM), th.randn(2, HORIZON, BATCH, ACTION_DIM)
    stacked = StackedDynamics(models).rollout(x0, actions, detach_feedback=detach_feedback)
    own = th.stack(
        [
            model.rollout(x0[k], HORIZON, actions=actions[k], detach_feedback=detach_feedback).states[1:]
            for k, model in enumerate(models)
        ]
    )
    th.testing.assert_close(stacked, own, rtol=1e-5, atol=1e-6)
    weights = th.randn_like(own)
    stacked_grads = th.autograd.grad((stacked * weights).sum(), [p for model in models for p in model.parameters()])
    own_grads = th.autograd.grad((own * weights).sum(), [p for model in models for p in model.parameters()])
    for stacked_grad, own_grad in zip(stacked_grads, own_grads):
        th.testing.assert_close(stacked_grad, own_grad, rtol=1e-4, atol=1e-6)


def test_split_critic_copies_give_each_slice_its_own_gradient():
    th.manual_seed(0)
    network = th.nn.Sequential(th.nn.Linear(4, 8), th.nn.ReLU(), th.nn.Linear(8, 3))
    inputs = th.randn(2, 6, 4)
    copies = StackedMLP.split_copies(network, 2)
    outputs = copies(inputs)
    th.testing.assert_close(outputs, network(inputs))
    (outputs[0].sum() + 3 * outputs[1].pow(2).sum()).backward()
    for copy_index, loss in ((0, lambda out: out.sum()), (1, lambda out: 3 * out.pow(2).sum())):
        expected = th.autograd.grad(loss(network(inputs[copy_index])), list(network.parameters()))
        for got, want in zip(copies.gradients(copy_index), expected):
            th.testing.assert_close(got, want)
    assert all(p.grad is None for p in network.parameters())  # the network itself is untouched


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("critic_update", ["literal", "relic", "frozen", "ema"])
@pytest.mark.parametrize("variables", ["random", 3])
def test_fused_update_matches_two_one_model_steps_from_the_same_weights(critic_update, variables, device):
    """
    The batched update equals the two-pass computation: ``f``'s step and ``h``'s step each taken alone from the
    weights before the update (the unfused code's ``_model_step``), on the same windows and variables; and ``g``
    ends where two Adam steps on those two steps' critic gradients take it.
    """
    th.manual_seed(0)
    trainer = InvariantModelTrainer(
        dynamics_kwargs=SIZES,
        critic_hidden=(16,),
        critic_output_dim=8,
        batch_size=BATCH,
        critic_update=critic_update,
        variables=variables,
        temperature=0.5,
        diagnostics_every=1,
        fused=True,
    )
    trainer.setup(OBS_DIM, ACTION_DIM, device)
    generator = th.Generator().manual_seed(1)
    windows = [random_windows(generator, device), random_windows(generator, device)]
    step_f, step_h = copy.deepcopy(trainer), copy.deepcopy(trainer)
    tolerance = PARAMETER_TOLERANCE[device]
    feed = iter(windows)
    th.manual_seed(2)
    metrics = trainer.update(lambda n: next(feed))
    th.manual_seed(2)
    metrics_f = step_f._model_step(step_f.model_f, step_f.model_h, windows[0], True, "f")
    th.manual_seed(2)
    step_h.draw_variables()  # the second model step draws its variables second
    metrics_h = step_h._model_step(step_h.model_h, step_h.model_f, windows[1], False, "h")
    assert max_difference(trainer.model_f, step_f.model_f) < tolerance
    assert max_difference(trainer.model_f, trainer.model_h) > 1e-3
    assert max_difference(trainer.model_h, step_h.model_h) < tolerance
    assert metrics["model_loss_h"] == pytest.approx(metrics_h["model_loss_h"], rel=1e-5)
    assert metrics["invariance_loss"] == pytest.approx(
        (metrics_f["invariance_loss"] + metrics_h["invariance_loss"]) / 2, rel=1e-4, abs=1e-9
    )
    for key in ("invariance_grad_ratio", "critic_similarity_spread"):
        assert trainer.diagnostics[key] == pytest.approx(step_f.diagnostics[key], rel=1e-4, abs=1e-9)
    if critic_update == "frozen":
        assert max_difference(trainer.critic, step_f.critic) == 0.0
        return
    # g: one Adam step per model step, each on that step's (clipped) gradient at the weights before the update:
    # step_f has taken the first; give it the second, the gradient h's lone step left on its copy of g
    critic_before = copy.deepcopy(step_f.critic)
    step_f.optimizer.zero_grad(set_to_none=True)
    for parameter, h_parameter in zip(step_f.critic.parameters(), step_h.critic.parameters()):
        parameter.grad = h_parameter.grad.clone()
    step_f.optimizer.step()
    assert max_difference(trainer.critic, step_f.critic) < tolerance and max_difference(trainer.critic, critic_before) > 1e-6


def test_files_saved_before_the_batched_pass_load_and_train_on():
    # the format main saved: one state dict per component (models, critic, one Adam over f, h and g) plus the schedule
    th.manual_seed(0)
    old = InvariantModelTrainer(dynamics_kwargs=SIZES, critic_hidden=(16,), critic_output_dim=8, batch_size=BATCH, fused=False)
    old.setup(OBS_DIM, ACTION_DIM)
    generator = th.Generator().manual_seed(3)
    for _ in range(3):
        old.update(lambda n: random_windows(generator))
    modules = {"model_f": old.model_f, "model_h": old.model_h, "critic": old.critic}
    state = {name: module.state_dict() for name, module in modules.items()}
    state["optimizer"] = old.optimizer.state_dict()
    state["schedule"] = {"n_updates": th.tensor(old.n_updates), "weight": th.tensor(old.weight, dtype=th.float64)}
    new = InvariantModelTrainer(dynamics_kwargs=SIZES, critic_hidden=(16,), critic_output_dim=8, batch_size=BATCH, fused=True)
    new.setup(OBS_DIM, ACTION_DIM)
    new.load_state_dict(copy.deepcopy(state))
    assert set(new.state_dict()) == set(state) and new.n_updates == 3
    for name, module in modules.items():
        assert max_difference(getattr(new, name), module) == 0.0
    # it trains on from the loaded Adam moments exactly as the unfused trainer does for the first model
    windows = [random_windows(generator), random_windows(generator)]
    th.manual_seed(4)
    feed = iter(windows)
    new.update(lambda n: next(feed))
    th.manual_seed(4)
    old._model_step(old.model_f, old.model_h, windows[0], False, "f")
    assert max_difference(new.model_f, old.model_f) < 1e-6


def test_fused_auto_batches_on_a_gpu_or_when_compiled_and_bad_values_are_refused():
    trainer = InvariantModelTrainer(dynamics_kwargs=SIZES, critic_hidden=(16,), critic_output_dim=8)
    trainer.setup(OBS_DIM, ACTION_DIM)
    assert trainer.fused == "auto" and not trainer.uses_fused_pass  # on the CPU, the measured faster sequential steps
    trainer.device = th.device("cuda")  # only the resolution is checked: nothing runs there
    assert trainer.uses_fused_pass
    trainer.device = th.device("cpu")
    trainer.enable_compilation()  # the compiled model update is the batched one
    assert trainer.uses_fused_pass
    with pytest.raises(ValueError, match="fused must be True, False or 'auto'"):
        InvariantModelTrainer(fused="yes")


@pytest.mark.cuda
def test_fused_auto_takes_the_batched_pass_on_a_gpu_and_trains_there():
    th.manual_seed(0)
    trainer = InvariantModelTrainer(dynamics_kwargs=SIZES, critic_hidden=(16,), critic_output_dim=8, batch_size=BATCH)
    trainer.setup(OBS_DIM, ACTION_DIM, "cuda")
    assert trainer.uses_fused_pass and next(trainer.model_f.parameters()).is_cuda
    generator = th.Generator().manual_seed(1)
    feed = itertools.cycle([random_windows(generator, "cuda"), random_windows(generator, "cuda")])
    losses = [trainer.update(lambda n: next(feed))["model_loss"] for _ in range(30)]
    assert all(np.isfinite(losses)) and np.mean(losses[-5:]) < 0.95 * np.mean(losses[:5])  # it fits the windows it sees


def test_fused_update_skips_only_the_model_whose_loss_is_not_finite():
    th.manual_seed(0)
    trainer = InvariantModelTrainer(
        dynamics_kwargs=SIZES, critic_hidden=(16,), critic_output_dim=8, batch_size=BATCH, fused=True
    )
    trainer.setup(OBS_DIM, ACTION_DIM)
    generator = th.Generator().manual_seed(1)
    windows = [random_windows(generator), random_windows(generator)]
    windows[1].observations[-1, 0, 0] = float("nan")  # a NaN target in h's minibatch only
    f_before, h_before, critic_before = (
        copy.deepcopy(module) for module in (trainer.model_f, trainer.model_h, trainer.critic)
    )
    feed = iter(windows)
    with pytest.warns(RuntimeWarning, match="non-finite model loss"):
        trainer.update(lambda n: next(feed))
    assert trainer.skipped_updates == 1
    assert (
        max_difference(trainer.model_f, f_before) > 1e-4 and max_difference(trainer.critic, critic_before) > 0
    )  # f's step taken
    assert max_difference(trainer.model_h, h_before) == 0.0  # h's skipped, weights untouched
