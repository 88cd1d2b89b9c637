"""compile_model: the compiled model loss matches the eager one, and compilation falls back cleanly where unavailable."""

import copy
import logging
import warnings
from typing import Any

import pytest
import torch as th

from sb3_invariant_mbrl import SACSVG
from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.compilation import COMPILED_METHODS, CompiledFunction
from sb3_invariant_mbrl.trainers import make_trainer

SIZES = dict(encoder_hidden=(8,), latent_dim=8, gru_hidden=8, gru_layers=1)


#: The devices each compiled-vs-eager test runs on; on a GPU the compiled functions capture CUDA graphs.
DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.cuda)]


def windows_feed(count: int, device: str = "cpu"):
    generator = th.Generator().manual_seed(0)
    windows = [
        TransitionWindows(
            th.randn(3, 8, 3, generator=generator).to(device),
            (th.rand(2, 8, 1, generator=generator) * 2 - 1).to(device),
            th.zeros(2, 8, device=device),
            th.zeros(2, 8, device=device),
        )
        for _ in range(count)
    ]
    return lambda: iter(windows)


def compilation_works() -> str | None:
    """Why ``torch.compile`` cannot run here (None when it can), from a one-op function."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            th.compile(lambda x: x * 2)(th.ones(2))
    except Exception as error:  # no C++ compiler, an unsupported Python, ...
        return f"torch.compile is unavailable here: {type(error).__name__}"
    return None


def skip_without_compilation() -> None:
    reason = compilation_works()
    if reason is not None:
        pytest.skip(reason)


def compiled_and_eager_losses(eager, device: str, updates: int = 3) -> tuple[Any, dict[str, list[float]]]:
    """A compiled twin of the set-up trainer ``eager``, and both trainers' losses on the same ``updates`` windows."""
    compiled = copy.deepcopy(eager)
    compiled.enable_compilation()
    losses = {}
    for name, trainer in (("eager", eager), ("compiled", compiled)):
        feed = windows_feed(updates * 2, device)()
        th.manual_seed(1)  # the same variable draws for the invariant trainer
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # a fallback would warn: it must not happen here
            losses[name] = [trainer.update(lambda n, feed=feed: next(feed))["model_loss"] for _ in range(updates)]
    assert all(function.compiled is not None for function in compiled._compiled.values())  # none fell back
    assert losses["eager"][0] != losses["eager"][-1]  # the models did train
    return compiled, losses


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch's own, raised while compiling
@pytest.mark.parametrize("device", DEVICES)
def test_compiled_mle_update_matches_the_eager_one(device):
    skip_without_compilation()
    th.manual_seed(0)
    eager = make_trainer("mle", dynamics_kwargs=SIZES, batch_size=8)
    eager.setup(3, 1, device)
    compiled, losses = compiled_and_eager_losses(eager, device)
    assert isinstance(compiled._compiled["model loss"], CompiledFunction)
    assert losses["compiled"] == pytest.approx(losses["eager"], rel=1e-5)
    for p, q in zip(eager.model.parameters(), compiled.model.parameters()):
        th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


@pytest.mark.cuda
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_compiled_invariant_update_on_a_gpu_matches_the_eager_batched_pass():
    # compiled, the invariant trainer takes the batched pass; on a GPU it is captured as CUDA graphs
    skip_without_compilation()
    th.manual_seed(0)
    eager = make_trainer(
        "invariant", dynamics_kwargs=SIZES, batch_size=8, critic_hidden=(16,), critic_output_dim=8, fused=True
    )
    eager.setup(3, 1, "cuda")
    compiled, losses = compiled_and_eager_losses(eager, "cuda", updates=4)
    assert losses["compiled"] == pytest.approx(losses["eager"], rel=1e-4)
    for name in ("model_f", "model_h", "critic"):
        for p, q in zip(getattr(eager, name).parameters(), getattr(compiled, name).parameters()):
            th.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)


@pytest.mark.cuda
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_compiled_sac_svg_learns_on_a_gpu_as_the_eager_one(tiny_kwargs):
    # CUDA graphs reuse their output memory: a value read after the next replay would be wrong or raise
    skip_without_compilation()
    kwargs = tiny_kwargs(learning_starts=50, value_expansion_starts=50, device="cuda")
    initial = [p.detach().clone() for p in SACSVG("Pendulum-v1", **kwargs).policy.parameters()]
    eager = SACSVG("Pendulum-v1", **kwargs).learn(150)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no fallback to eager
        compiled = SACSVG("Pendulum-v1", compile_model=True, **kwargs).learn(150)
    assert all(getattr(compiled, name).compiled is not None for name in COMPILED_METHODS)
    moved = max((p - q).abs().max().item() for p, q in zip(eager.policy.parameters(), initial))
    apart = max((p - q).abs().max().item() for p, q in zip(eager.policy.parameters(), compiled.policy.parameters()))
    assert moved > 1e-3 and apart < 0.1 * moved  # trained, and to where the eager run went


def test_unavailable_compilation_warns_once_and_runs_eagerly(monkeypatch, tiny_kwargs, tmp_path):
    def refuse(*args, **kwargs):
        raise RuntimeError("Dynamo is not supported here\nmore lines")

    monkeypatch.setattr(th, "compile", refuse)
    with pytest.warns(
        RuntimeWarning,
        match=r"torch.compile is unavailable for the critic loss \(RuntimeError: Dynamo is not supported here\)",
    ) as record:
        model = SACSVG("Pendulum-v1", compile_model=True, **tiny_kwargs(learning_starts=50, value_expansion_starts=50))
    assert all("\n" not in str(w.message) for w in record)
    assert all(isinstance(getattr(model, name), CompiledFunction) for name in COMPILED_METHODS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model.learn(80)
    eager = SACSVG("Pendulum-v1", **tiny_kwargs(learning_starts=50, value_expansion_starts=50)).learn(
        80
    )  # seeds the global RNGs anew
    # the fallback is the eager code: the same numbers (the trainer's compiled loss fell back too)
    for p, q in zip(model.policy.parameters(), eager.policy.parameters()):
        assert th.equal(p, q)
    model.save(tmp_path / "compiled.zip")  # the compiled wrappers are not saved
    loaded = SACSVG.load(tmp_path / "compiled.zip")
    assert loaded.compile_model and all(
        name not in vars(loaded) or isinstance(vars(loaded)[name], CompiledFunction) for name in COMPILED_METHODS
    )


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch's own, raised while compiling
def test_a_compiled_factored_model_with_a_sparse_mask_matches_eager_without_graph_break_warnings(caplog):
    """The kept-inputs choice reads the mask on the host; compiled code must call it, not trace it (a warning each time)."""
    skip_without_compilation()
    from tests.test_causal import sparse_model

    model = sparse_model(seed=6)
    assert model.kept_inputs() is not None
    model.set_parent_mask(model.parent_mask.clone())  # a new mask version: the compiled call makes the choice again
    inputs = th.randn(4, 34)
    torch_logger = logging.getLogger("torch")  # torch's loggers do not propagate to the root logger
    torch_logger.addHandler(caplog.handler)
    try:
        with caplog.at_level("WARNING", logger="torch"):
            compiled = th.compile(model.delta)(inputs)
    finally:
        torch_logger.removeHandler(caplog.handler)
    th.testing.assert_close(compiled, model.delta(inputs))
    assert not [record for record in caplog.records if "Graph break" in record.getMessage()]
