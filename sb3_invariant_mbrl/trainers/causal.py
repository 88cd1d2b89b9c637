"""
The causal model trainer: a factored dynamics model (one network per state variable, each reading only its parents)
whose parent mask is found from the data, then fit by multi-step MSE as the MLE trainer fits its model.

The schedule runs on :meth:`~CausalModelTrainer.update` calls alone (as SACSVG and the offline commands drive a
trainer): the first ``warmup_updates`` updates are the discovery rule's warm-up
(:mod:`~sb3_invariant_mbrl.trainers.discovery`), the next update fixes the mask, and every later update fits the
masked model by multi-step MSE. ``docs/causal_model.md`` describes the options, ``research/causal_model.md`` the
measurements.
"""

import dataclasses
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from torch import nn

import sb3_invariant_mbrl.trainers.tested_discovery  # noqa: F401  (registers the default rule, "drop_test")
from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.option_checks import (
    OptionCheck,
    boolean,
    check_options,
    integer_at_least,
    layer_sizes,
    model_options,
    number_above,
    one_of,
    optional,
    options_dict,
    options_mapping,
)
from sb3_invariant_mbrl.trainers.base import WindowSampler
from sb3_invariant_mbrl.trainers.discovery import (
    DISCOVERY_RULES,
    ParentDiscovery,
    check_discovery_options,
    held_out,
    one_step_errors,
)
from sb3_invariant_mbrl.trainers.losses import multistep_mse
from sb3_invariant_mbrl.trainers.mle import MLEModelTrainer
from sb3_invariant_mbrl.world_model.factored import FactoredDynamics

#: Sizes of ``RecurrentDynamics`` that the presets and the offline fit configuration pass in ``dynamics_kwargs``;
#: the factored model has no such parts and ignores them (its size is ``hidden``).
RECURRENT_SIZE_KEYS = frozenset({"encoder_hidden", "latent_dim", "gru_hidden", "gru_layers", "decoder_hidden"})
#: What the warm-up fits: every transition of a window from its real state, or the open-loop window as after it.
WARMUP_LOSSES = ("one_step", "multi_step")

#: The default discovery rule; the rule of files saved before the rule's name was saved with the trainer's state (the
#: default until issue 40's calibration); the key of that name in the state.
DEFAULT_DISCOVERY, LEGACY_DISCOVERY, RULE_STATE_KEY = "drop_test", "drop", "discovery_rule"
#: Defaults of the options whose use depends on the rule (None in the signature means "not given", so that an option
#: given to a rule that does not use it is reported).
WARMUP_UPDATES = 500
GATE_LEARNING_RATE = 1e-2

#: A parent mask as the user gives it: a boolean array-like, or the id of an env whose ``unwrapped.parents()`` is it.
MaskSpec = str | np.ndarray | Sequence[Sequence[bool]]


def check_mask_spec(name: str, spec: Any) -> None:
    """
    Refuse a :data:`MaskSpec` that is not one: an env id that is not registered, or an array that is not 2-D or whose
    entries are not booleans (True/False, or exactly 0 and 1); warn about a mask without a single edge. The shape is
    checked at setup (:func:`resolve_mask`), where the model's sizes are known.

    :param name: The argument's name, for the messages.
    """
    if isinstance(spec, str):
        import sb3_invariant_mbrl.envs  # noqa: F401  (registers the testbed ids)

        try:
            gym.spec(spec)
        except gym.error.Error as error:
            raise ValueError(
                f"{name}={spec!r} is not a registered env id ({error}): give the id of an env with parents(), such as "
                "'SpuriousCorrelation-v0', or the mask as a boolean array."
            ) from None
        return
    try:
        mask = np.asarray(spec)
    except ValueError:  # numpy refuses a ragged list
        raise ValueError(
            f"{name} must be a 2-D boolean array or an env id with parents(), got rows of unequal length."
        ) from None
    numeric = np.issubdtype(mask.dtype, np.number)
    if mask.ndim != 2 or not (mask.dtype == bool or numeric):
        got = f"shape {mask.shape}" if mask.ndim != 2 else f"entries of type {mask.dtype}"
        raise ValueError(f"{name} must be a 2-D boolean array or an env id with parents(), got {got}.")
    if numeric and not np.isin(mask, (0, 1)).all():
        other = mask[~np.isin(mask, (0, 1))].flat[0].item()
        raise ValueError(f"{name} must hold True/False (or 0/1) entries, one per edge, got {other!r}.")
    if not mask.any():
        warnings.warn(f"{name} has no edge at all: no state variable reads any input; check the mask.", stacklevel=5)


def resolve_mask(spec: MaskSpec, obs_dim: int, action_dim: int, name: str) -> np.ndarray:
    """
    A boolean ``(obs_dim, obs_dim + action_dim)`` mask from ``spec`` (see :data:`MaskSpec`, checked by
    :func:`check_mask_spec`).

    :param name: The argument's name, for the error message.
    """
    if isinstance(spec, str):
        import sb3_invariant_mbrl.envs  # noqa: F401  (registers the testbed ids)

        env = gym.make(spec)
        if not hasattr(env.unwrapped, "parents"):
            raise ValueError(f"{name}={spec!r}: that env has no parents() method; give the mask as a boolean array.")
        spec = env.unwrapped.parents()  # type: ignore[attr-defined]
        env.close()
    mask = np.asarray(spec, dtype=bool)
    expected = (obs_dim, obs_dim + action_dim)
    if mask.shape != expected:
        raise ValueError(
            f"{name} has shape {mask.shape}; this model needs {expected} (state variables x [state, action] inputs)."
        )
    return mask


#: The check of each of the causal trainer's own options (the rule's: ``check_discovery_options``).
CAUSAL_OPTION_CHECKS: dict[str, OptionCheck] = {
    "discovery": one_of(DISCOVERY_RULES),
    "mask": optional(check_mask_spec),
    "reference_mask": optional(check_mask_spec),
    "warmup_updates": optional(integer_at_least(1)),
    "keep_self_edges": boolean,
    "warmup_loss": one_of(WARMUP_LOSSES),
    "discovery_kwargs": options_mapping,
    "gate_learning_rate": optional(number_above(0.0)),
    "variable_hidden": optional(layer_sizes),
    "detach_feedback": boolean,
}

#: ``FactoredDynamics``' sizes in ``dynamics_kwargs`` (the other keys it takes are not checked here).
FACTORED_SIZE_CHECKS: dict[str, OptionCheck] = {"hidden": layer_sizes}


def rules_given_a_mask() -> list[str]:
    """The names of the discovery rules given the parents (``takes_mask``), sorted; the research shelf's included."""
    return [name for name in DISCOVERY_RULES.all_names() if DISCOVERY_RULES[name].takes_mask]


def check_causal_options(options: Mapping[str, Any]) -> None:
    """
    The one check of the causal trainer's options, called when it is constructed: a one-line ``ValueError`` naming
    the option for a value of the wrong kind or range (the rule's ``discovery_kwargs`` too,
    :func:`~sb3_invariant_mbrl.trainers.discovery.check_discovery_options`), and a warning for an option the chosen
    rule does not use.

    :param options: Every argument of :class:`CausalModelTrainer` but ``kwargs``, as given (None: not given). The
        model's sizes (``dynamics_kwargs``) are checked by :meth:`CausalModelTrainer.check_dynamics_kwargs`.
    """
    check_options(CAUSAL_OPTION_CHECKS, options, "CausalModelTrainer")
    name = options["discovery"]
    rule = DISCOVERY_RULES[name]
    if (options["mask"] is not None) != rule.takes_mask:
        raise ValueError(
            f"discovery={name!r} needs mask= (the parents to use)"
            if rule.takes_mask
            else f"mask= (the parents to use) is only for discovery={' or '.join(map(repr, rules_given_a_mask()))}."
        )
    warmup_updates = WARMUP_UPDATES if options["warmup_updates"] is None else options["warmup_updates"]
    check_discovery_options(name, options_dict("discovery_kwargs", options["discovery_kwargs"]), warmup_updates)
    for option, used in (("warmup_updates", rule.has_warmup), ("gate_learning_rate", rule.learns_parameters)):
        if options[option] is not None and not used:
            warnings.warn(f"{option}={options[option]!r} has no effect with discovery={name!r}: leave it out.", stacklevel=4)


def check_factored_sizes(dynamics_kwargs: Mapping[str, Any]) -> None:
    """Refuse ``dynamics_kwargs`` that ``FactoredDynamics`` does not take (the recurrent sizes pass, ignored)."""
    accepted = model_options(FactoredDynamics)
    unknown = sorted(set(dynamics_kwargs) - set(accepted) - RECURRENT_SIZE_KEYS)
    if unknown:
        raise ValueError(f"dynamics_kwargs {unknown} are not options of FactoredDynamics (its options: {accepted}).")
    sizes = {key: value for key, value in dynamics_kwargs.items() if key in FACTORED_SIZE_CHECKS}
    check_options(FACTORED_SIZE_CHECKS, sizes, "FactoredDynamics", prefix="dynamics_kwargs ")


def edge_agreement(learned: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """Precision, recall and F1 of the learned edges against a reference mask, over every entry of the masks."""
    true_positive = float((learned & reference).sum())
    precision = true_positive / max(float(learned.sum()), 1.0)
    recall = true_positive / max(float(reference.sum()), 1.0)
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": precision, "recall": recall, "f1": f1}


class CausalModelTrainer(MLEModelTrainer):
    """
    Fits a :class:`~sb3_invariant_mbrl.world_model.factored.FactoredDynamics` model and its parent mask.

    :param discovery: How the parents are found: ``"drop_test"`` (the default when None: the drop-one-input warm-up,
        then a statistical test on held-out transitions, retested as the data grow;
        :mod:`~sb3_invariant_mbrl.trainers.tested_discovery`) or ``"dense"`` (every edge). The research shelf's rules
        are found by name too (:mod:`sb3_invariant_mbrl.research.discovery`): ``"oracle"`` (the mask given as
        ``mask``), ``"drop"`` (the fixed-ratio test, the default before issue 40) and ``"gated"``.
    :param mask: The oracle's mask (only with ``discovery="oracle"``): a boolean ``(obs_dim, obs_dim + action_dim)``
        array in the layout of the testbed's ``parents()`` (True/False or 0/1 entries; anything else is refused, and
        a mask without an edge warns), or the id of an env with ``parents()`` (e.g. ``"SpuriousCorrelation-v0"``).
    :param reference_mask: A ground-truth mask (same forms as ``mask``): ``update()`` then reports the precision,
        recall and F1 of the current mask against it.
    :param warmup_updates: Updates of the rule's warm-up before the mask is fixed (not used by ``"dense"`` and
        ``"oracle"``: given to them, a warning). The default 500 leaves 500 to 1000 updates of fine-tuning in an
        offline fit of 1000 to 1500 updates; online, the mask is fixed 500 model updates after the first, on the data
        collected by then.
    :param keep_self_edges: Always keep ``x_i -> x_i'``: the delta model carries ``x_i`` anyway, and the drop test
        cannot judge these edges. False lets the rule decide them too.
    :param warmup_loss: ``"one_step"`` (default): the warm-up fits each transition of a window from its real state,
        the question the parent tests ask (in open-loop rollouts the recorded actions leak unmodelled state, which
        rewards spurious edges); ``"multi_step"``: the open-loop multi-step MSE, as after the warm-up.
    :param discovery_kwargs: Options of the rule (e.g. ``fdr``, ``min_rise``, ``rise_scale``, ``retest_growth`` for
        ``"drop_test"``; ``drop_threshold``, ``score_windows`` for ``"drop"``; ``dense_updates``, ``sparsity_price``
        for ``"gated"``).
    :param gate_learning_rate: Adam learning rate of the gates' logits (``"gated"`` only; default 1e-2).
    :param variable_hidden: Hidden widths of each variable's network, overriding ``dynamics_kwargs``' ``hidden`` (the
        offline commands fill ``dynamics_kwargs`` with recurrent sizes, so ``--trainer-kwargs`` sizes the model here).
    :param detach_feedback: As in :class:`MLEModelTrainer` (default True); applies to the multi-step fits.
    :param kwargs: See :class:`~sb3_invariant_mbrl.trainers.base.ModelTrainer`. ``dynamics_kwargs`` are
        :class:`FactoredDynamics`'s (``hidden``, ``activation``); the recurrent sizes the presets pass
        (:data:`RECURRENT_SIZE_KEYS`) are ignored.
    """

    def __init__(
        self,
        discovery: str | None = None,
        mask: MaskSpec | None = None,
        reference_mask: MaskSpec | None = None,
        warmup_updates: int | None = None,
        keep_self_edges: bool = True,
        warmup_loss: str = "one_step",
        discovery_kwargs: dict[str, Any] | None = None,
        gate_learning_rate: float | None = None,
        variable_hidden: Sequence[int] | None = None,
        detach_feedback: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(detach_feedback=detach_feedback, **kwargs)
        #: Whether the rule was named (a state saved before rules' names were saved is then taken as that rule's).
        self.discovery_given = discovery is not None
        discovery = DEFAULT_DISCOVERY if discovery is None else discovery
        check_causal_options(
            dict(
                discovery=discovery,
                mask=mask,
                reference_mask=reference_mask,
                warmup_updates=warmup_updates,
                keep_self_edges=keep_self_edges,
                warmup_loss=warmup_loss,
                discovery_kwargs=discovery_kwargs,
                gate_learning_rate=gate_learning_rate,
                variable_hidden=variable_hidden,
                detach_feedback=detach_feedback,
            ),
        )
        self.discovery_name, self.mask_spec, self.reference_spec = discovery, mask, reference_mask
        self.warmup_updates = WARMUP_UPDATES if warmup_updates is None else warmup_updates
        self.keep_self_edges, self.warmup_loss = keep_self_edges, warmup_loss
        self.discovery_kwargs = dict(discovery_kwargs or {})
        self.gate_learning_rate = GATE_LEARNING_RATE if gate_learning_rate is None else gate_learning_rate
        self.variable_hidden = None if variable_hidden is None else tuple(variable_hidden)
        self.reference: np.ndarray | None = None
        self._mask_cache: np.ndarray | None = None

    @classmethod
    def check_dynamics_kwargs(cls, dynamics_kwargs: Mapping[str, Any]) -> None:
        check_factored_sizes(dynamics_kwargs)

    @classmethod
    def ignored_dynamics_kwargs(cls, dynamics_kwargs: Mapping[str, Any]) -> list[str]:
        return sorted(set(dynamics_kwargs) & RECURRENT_SIZE_KEYS)

    def make_dynamics(self) -> FactoredDynamics:  # type: ignore[override]
        sizes = {key: value for key, value in self.dynamics_kwargs.items() if key not in RECURRENT_SIZE_KEYS}
        if self.variable_hidden is not None:
            sizes["hidden"] = self.variable_hidden
        return FactoredDynamics(self.obs_dim, self.action_dim, **sizes).to(self.device)

    def _build(self) -> None:
        self.model = self.make_dynamics()
        options: dict[str, Any] = dict(warmup_updates=self.warmup_updates, keep_self_edges=self.keep_self_edges)
        if self.mask_spec is not None:
            options["mask"] = th.as_tensor(resolve_mask(self.mask_spec, self.obs_dim, self.action_dim, "mask"))
        self.discovery: ParentDiscovery = DISCOVERY_RULES[self.discovery_name](
            self.obs_dim, self.action_dim, **options, **self.discovery_kwargs
        ).to(self.device)
        if self.reference_spec is not None:
            self.reference = resolve_mask(self.reference_spec, self.obs_dim, self.action_dim, "reference_mask")
        groups: list[dict[str, Any]] = [{"params": list(self.model.parameters())}]
        if list(self.discovery.parameters()):
            groups.append({"params": list(self.discovery.parameters()), "lr": self.gate_learning_rate})
        self.optimizer = th.optim.Adam(groups, lr=self.learning_rate)
        if not self.discovery.has_warmup:
            self._fix_mask(None)  # type: ignore[arg-type]  (these rules do not sample)

    @property
    def rollout_model(self) -> FactoredDynamics:
        return self.model

    def components(self) -> dict[str, nn.Module | th.optim.Optimizer]:
        return {"model": self.model, "discovery": self.discovery, "optimizer": self.optimizer}

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), RULE_STATE_KEY: self.discovery_name}

    def load_state_dict(self, state: dict[str, Any], strict: bool = True) -> None:
        """
        Load a saved state. One saved by another discovery rule than this trainer's default is loaded into that rule
        (a state without the rule's name, saved before names were saved, is the old default's, ``"drop"``); one saved
        by another rule than a rule given by name is refused in one line.
        """
        state = dict(state)
        saved_rule = state.pop(RULE_STATE_KEY, None)
        if saved_rule is None and not self.discovery_given:
            saved_rule = LEGACY_DISCOVERY
        if saved_rule is not None and saved_rule != self.discovery_name:
            if self.discovery_given:
                raise ValueError(
                    f"This causal trainer state was saved with discovery={saved_rule!r}, not {self.discovery_name!r}: "
                    f"build the trainer with discovery={saved_rule!r} to load it."
                )
            self.discovery_name = saved_rule  # the saved rule, with the model and optimizer built again around it
            self._build()
        super().load_state_dict(state, strict)
        self._mask_cache = None

    @property
    def mask_fixed(self) -> bool:
        """Whether the warm-up is over and the mask fixed."""
        self.check_setup("mask_fixed")
        return bool(self.discovery.mask_fixed)

    def parent_mask(self) -> np.ndarray:
        """
        The model's parent mask, boolean ``(obs_dim, obs_dim + action_dim)`` in the layout of the testbed's
        ``parents()`` (rows: predicted state variables; columns: state variables, then action dimensions). Every
        edge until the mask is fixed.
        """
        self.check_setup("parent_mask()")
        if self._mask_cache is None:
            self._mask_cache = self.model.parent_mask.detach().cpu().numpy() > 0.5
        return self._mask_cache.copy()

    def fix_mask(self, sample: WindowSampler) -> None:
        """End the warm-up now: choose the mask with the rule (drawing its windows from ``sample``) and fix it."""
        self.check_setup("fix_mask()")
        self._fix_mask(sample)

    def fitted_windows(self, windows: TransitionWindows) -> TransitionWindows:
        """``windows`` without those the rule holds out of every fit for its test (all of them for the other rules)."""
        share = self.discovery.held_out_share
        if not share:
            return windows
        keep = ~held_out(windows, share)
        return TransitionWindows(
            **{field.name: getattr(windows, field.name)[:, keep] for field in dataclasses.fields(windows)}
        )

    def _fix_mask(self, sample: WindowSampler) -> None:
        self.discovery.set_data_size(self.data_size)
        self.model.set_parent_mask(self.discovery.choose_mask(self.model, sample))
        self.discovery.mask_fixed.fill_(True)
        self._mask_cache = None

    def warmup_loss_of(self, windows: TransitionWindows, input_mask: th.Tensor | None) -> th.Tensor:
        """The warm-up's fit loss (see ``warmup_loss``) through the rule's input mask of this update."""
        if self.warmup_loss == "one_step":
            errors = one_step_errors(self.model, windows, input_mask)
            return 0.5 * errors.clamp_min(1e-12).log().mean() if self.discovery.log_likelihood else errors.mean()
        current, predicted = windows.observations[0], []
        for t in range(windows.actions.shape[0]):
            feed = current.detach() if self.detach_feedback else current
            current = self.model.predict(feed, windows.actions[t], input_mask)
            predicted.append(current)
        return multistep_mse(th.stack(predicted), windows.observations[1:])

    def advance_schedule(self, sample: WindowSampler) -> bool:
        """
        What :meth:`update` does before its step: start a retest (every edge back) when the rule says one is due at
        the data size, and choose and fix the mask when the warm-up is over.

        :return: Whether the mask was chosen now.
        """
        self.check_setup("advance_schedule()")
        discovery = self.discovery
        updates_done = int(discovery.updates_done)
        if self.mask_fixed and discovery.retest_due(self.data_size):
            discovery.start_retest(updates_done)
            self.model.set_parent_mask(th.ones_like(self.model.parent_mask))  # every edge can come back
            self._mask_cache = None
        if not self.mask_fixed and discovery.warmup_over(updates_done):
            self._fix_mask(sample)
            return True
        return False

    def update(self, sample: WindowSampler) -> dict[str, float]:
        self.check_setup("update()")
        discovery = self.discovery
        self.advance_schedule(sample)
        updates_done = int(discovery.updates_done)
        windows = self.fitted_windows(sample(self.batch_size))
        metrics: dict[str, float] = {}
        if self.mask_fixed:
            loss = total = self.compiled(self.model_loss, "model loss")(windows.observations, windows.actions)
        else:
            loss = total = self.warmup_loss_of(windows, discovery.warmup_mask(windows.actions.shape[1], updates_done))
            penalty = discovery.penalty(updates_done)
            if penalty is not None:
                total = loss + penalty
                metrics["sparsity_penalty"] = penalty.item()
            metrics.update(discovery.metrics(updates_done))
        self.optimizer_step(total, self.optimizer, list(self.model.parameters()), list(discovery.parameters()))
        discovery.updates_done.add_(1)
        mask = self.parent_mask()
        metrics.update(model_loss=loss.item(), n_edges=float(mask.sum()), mask_fixed=float(self.mask_fixed))
        if self.reference is not None:
            metrics.update(edge_agreement(mask, self.reference))
        return metrics


class FactoredModelTrainer(CausalModelTrainer):
    """
    The factored world model with every edge (``model_trainer="factored"``): one small network per state variable
    reading the whole ``[state, action]``, fit by multi-step MSE from the first update; memoryless, unlike the GRU
    model of ``"mle"``. It is :class:`CausalModelTrainer` with ``discovery="dense"`` (every option of that trainer is
    taken). When to use it: ``docs/causal_model.md``.

    :param discovery: As :class:`CausalModelTrainer`'s; ``"dense"`` (every edge) by default.
    :param kwargs: :class:`CausalModelTrainer`'s other options.
    """

    def __init__(self, discovery: str = "dense", **kwargs: Any) -> None:
        super().__init__(discovery=discovery, **kwargs)
