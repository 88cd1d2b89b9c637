"""compile_model: the compiled model loss matches the eager one, and compilation falls back cleanly where unavailable."""

import copy
import warnings

import pytest
import torch as th

from sb3_invariant_mbrl import SACSVG
from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.compilation import COMPILED_METHODS, CompiledFunction
from sb3_invariant_mbrl.trainers import make_trainer

SIZES = dict(encoder_hidden=(8,), latent_dim=8, gru_hidden=8, gru_layers=1)


def windows_feed(count: int):
    generator = th.Generator().manual_seed(0)
    windows = [
        TransitionWindows(
            th.randn(3, 8, 3, generator=generator),
            th.rand(2, 8, 1, generator=generator) * 2 - 1,
            th.zeros(2, 8),
            th.zeros(2, 8),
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


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch's own, raised while compiling
def test_compiled_mle_update_matches_the_eager_one():
    reason = compilation_works()
    if reason is not None:
        pytest.skip(reason)
    th.manual_seed(0)
    eager = make_trainer("mle", dynamics_kwargs=SIZES, batch_size=8)
    eager.setup(3, 1)
    compiled = copy.deepcopy(eager)
    compiled.enable_compilation()
    losses = {}
    for name, trainer in (("eager", eager), ("compiled", compiled)):
        feed = windows_feed(3)()
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # a fallback would warn: it must not happen here
            losses[name] = [trainer.update(lambda n, feed=feed: next(feed))["model_loss"] for _ in range(3)]
    assert (
        isinstance(compiled._compiled["model loss"], CompiledFunction)
        and compiled._compiled["model loss"].compiled is not None
    )
    assert losses["compiled"] == pytest.approx(losses["eager"], rel=1e-5)
    for p, q in zip(eager.model.parameters(), compiled.model.parameters()):
        th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    assert losses["eager"][0] != losses["eager"][-1]  # the models did train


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
