"""The model-invariant trainer of Tomar et al. (2021): two dynamics models made invariant to each other."""

from collections import deque
from collections.abc import Sequence
from typing import Any

import torch as th
from torch import nn

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.registry import moved_to_research
from sb3_invariant_mbrl.trainers.base import ModelTrainer, WindowSampler
from sb3_invariant_mbrl.trainers.critics import CRITIC_UPDATES, InvarianceCritic
from sb3_invariant_mbrl.trainers.fused_invariant import FusedModelSteps
from sb3_invariant_mbrl.trainers.invariance_strength import WEIGHT_RANGE_MEASUREMENTS, InvarianceStrength
from sb3_invariant_mbrl.trainers.losses import (
    all_variables_critic_input,
    invariance_loss,
    multistep_mse,
    variable_critic_input,
)
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics
from sb3_invariant_mbrl.world_model.mlp import build_mlp

INVARIANCE_MODES = ("per_variable", "per_state")
INVARIANCE_STEPS = ("all", "last", "first")
VARIABLE_CHOICES = ("random", "all")
MODEL_SCHEDULES = ("random", "both")


class InvariantModelTrainer(FusedModelSteps, InvarianceStrength, ModelTrainer):
    """
    Fits two independently initialized recurrent dynamics models ``f`` and ``h`` (paper Section 6 and the
    appendix pseudocode). A model step takes ``L = multi-step MSE on its own freshly sampled windows +
    weight * invariance_loss``, where the invariance term compares, through the critic ``g``, its predictions of
    a state variable with those of the other model on the same windows (the other side is a constant).

    **The defaults are the pseudocode's term**, with one change: both models are stepped every update
    (``update_models="both"``), so the actor's model gets as many updates as an MLE trainer's.

    **What it costs, and what it buys.** Two models and a critic cost 2.8x MLE's time per model update at the paper's
    sizes, and InvariantSACSVG-H3 2.5x SACSVG-H3's time per env step with the CPU preset on HalfCheetah-v4
    (``benchmarks/results/timing.md``); with the pseudocode's critic the invariance term was measured inert (the
    critic collapses; the trainer warns when it sees this). Whether the trainer buys anything in learning is what
    issue 39's 10-seed evidence decides (``docs/evidence.md``); until it does, ``model_trainer="mle"`` is the cheaper
    choice.

    The pseudocode in full and the variant with a living critic are on the research shelf
    (``model_trainer="invariant_literal"`` / ``"invariant_living"``, :mod:`sb3_invariant_mbrl.research.trainers`);
    ``critic_update``, ``temperature`` and ``target_grad_ratio`` are the options they set.

    :param invariance_weight: Weight ``lambda`` of the invariance term (the paper gives none: 1). Ignored when
        ``target_grad_ratio`` is set.
    :param critic_hidden: Hidden widths of the critic ``g`` (paper, Table 3: one hidden layer of 512).
    :param critic_output_dim: Output width of ``g``, the vectors whose cosine similarities are compared. The
        paper does not give it; 128 is the projection width of SimCLR, whose critic the paper borrows.
    :param invariance: ``"per_variable"`` (the paper): ``g`` sees ``[z_i, one_hot(i)]`` for a state variable
        ``i``; ``"per_state"`` (the appendix ablation): ``g`` sees the whole predicted state.
    :param invariance_steps: Which predicted steps of the multi-step rollout the invariance term covers:
        ``"all"`` (default, the mean over every predicted step), ``"last"`` or ``"first"``. The paper's model is
        one-step; for a recurrent model the notes take it on every step.
    :param rollout_model: ``"f"`` or ``"h"``: the model the actor rolls through. The paper does not say; the
        two are interchangeable by construction, so ``"f"``.
    :param detach_feedback: As in :class:`MLEModelTrainer` (default True, the reference's choice); applies
        to the MLE and the invariance term alike, both computed on the same rollout of the chosen model.
    :param critic_update: How ``g`` is trained: ``"literal"`` (the pseudocode: by the KL it measures). The research
        shelf's ``"relic"`` (plus ReLIC's contrastive loss), ``"frozen"`` (random, fixed) and ``"ema"`` (the KL
        measured through a moving average of ``g``) are found by name too
        (:data:`~sb3_invariant_mbrl.trainers.critics.CRITIC_UPDATES`).
    :param temperature: Divides the cosine similarities before the softmaxes (the pseudocode: none, 1; ReLIC
        uses one).
    :param target_grad_ratio: If set, the weight is chosen at every measurement so that the invariance term's
        gradient on the model is this fraction of the MLE gradient's norm (capped at ``max_invariance_weight``),
        instead of a raw ``lambda``. The weight is held until the next measurement, so between measurements the
        ratio drifts from the target: the logged ``invariance_grad_ratio`` is measured with the held weight,
        before it is re-chosen. With a live critic the raw gradient grows roughly as ``1 / temperature**2``.
    :param max_invariance_weight: Cap on the weight that ``target_grad_ratio`` may choose.
    :param warmup_updates: Updates with the MLE term only (the critic still learns), before the invariance term.
    :param variables: ``"random"`` (the pseudocode: one random variable per update; each variable gets the term
        once in ``obs_dim`` updates), ``"all"`` (every variable in one batched pass, one-hot per variable) or an
        integer ``k``: ``k`` distinct random variables per model step in one batched pass (all of them when
        ``obs_dim <= k``). The critic's cost grows with the number of variables, so ``"all"`` is dear on Humanoid.
    :param update_models: ``"random"`` (the pseudocode: one model, drawn at random, is stepped per update, so
        the actor's model gets half the steps of an MLE trainer) or ``"both"`` (each model takes one step per
        update, each on its own minibatch, against the other's predictions on that minibatch).
    :param fused: With ``update_models="both"``, True runs both model steps as one batched pass: the two
        models' rollouts, and the critic's copies, stacked into batched matmuls, both steps taken from the same
        weights. False takes them one after the other, so ``h``'s step sees ``f`` and ``g`` after ``f``'s step.
        Each model keeps its own minibatch, loss, gradient clip and Adam moments either way, and ``g`` takes one
        step per model step. ``"auto"`` (default): batched on a GPU and with ``compile_model`` (the compiled pass
        is the batched one), else one after the other (the measurements behind the choice: ``research/speed.md``).
    :param critic_momentum: Momentum of the ``"ema"`` critic's average.
    :param diagnostics_every: Measure the diagnostics every this many updates (each measurement costs two extra
        backward passes; ``target_grad_ratio`` re-chooses the weight there): ``invariance_grad_ratio``
        (``w * ||grad inv|| / ||grad MLE||`` on the stepped model, ``w`` the weight the steps since the previous
        measurement used), ``invariance_raw_grad_ratio`` (the same at ``w = 1``), ``invariance_weight`` (the weight
        from this measurement on), ``invariance_weight_min`` and ``_max`` (over the weights chosen at the last
        :data:`WEIGHT_RANGE_MEASUREMENTS` measurements) and ``critic_similarity_spread`` (the std. of the critic's
        cosine matrix). In the warm-up the weight counts as 0.
    :param inert_threshold: Warn once when ``invariance_grad_ratio`` stays below this ...
    :param inert_patience: ... for this many consecutive measurements (after the warm-up).
    :param kwargs: See :class:`ModelTrainer` (sizes, learning rate, batch size, gradient clip).

    One Adam optimizer holds ``f``, ``h`` and ``g`` (the pseudocode's ``update(f, h, g)``); a model not stepped
    has no gradient, so Adam leaves its weights and moments untouched. The stepped model and ``g`` are
    clipped separately to ``max_grad_norm``. The metrics ``model_loss_f`` and ``model_loss_h`` are measured
    before the step on the update's minibatches.
    """

    #: The critic ``g`` of each preset: Table 3's one hidden layer of 512 for the paper, one of 64 with 32 outputs on a
    #: CPU (``SACSVG(preset=...)``; the variants on the research shelf inherit them).
    preset_kwargs = {
        "paper": dict(critic_hidden=(512,), critic_output_dim=128),
        "cpu": dict(critic_hidden=(64,), critic_output_dim=32),
    }

    def __init__(
        self,
        invariance_weight: float = 1.0,
        critic_hidden: Sequence[int] = (512,),
        critic_output_dim: int = 128,
        invariance: str = "per_variable",
        invariance_steps: str = "all",
        rollout_model: str = "f",
        detach_feedback: bool = True,
        critic_update: str = "literal",
        temperature: float = 1.0,
        target_grad_ratio: float | None = None,
        max_invariance_weight: float = 1e3,
        warmup_updates: int = 0,
        variables: str | int = "random",
        update_models: str = "both",
        fused: bool | str = "auto",
        critic_momentum: float = 0.99,
        diagnostics_every: int = 10,
        inert_threshold: float = 1e-3,
        inert_patience: int = 50,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        for name, value, allowed in (
            ("invariance", invariance, INVARIANCE_MODES),
            ("invariance_steps", invariance_steps, INVARIANCE_STEPS),
            ("rollout_model", rollout_model, ("f", "h")),
            ("update_models", update_models, MODEL_SCHEDULES),
        ):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}.")
        if critic_update not in CRITIC_UPDATES:
            raise ValueError(CRITIC_UPDATES.unknown(critic_update))
        if not (
            variables in VARIABLE_CHOICES
            or (isinstance(variables, int) and not isinstance(variables, bool) and variables >= 1)
        ):
            raise ValueError(f"variables must be one of {VARIABLE_CHOICES} or an integer >= 1, got {variables!r}.")
        for name, value in (("temperature", temperature), ("max_invariance_weight", max_invariance_weight)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}.")
        if target_grad_ratio is not None and not target_grad_ratio > 0:
            raise ValueError(f"target_grad_ratio must be > 0 or None, got {target_grad_ratio}.")
        if invariance_weight < 0 or warmup_updates < 0 or diagnostics_every < 1 or inert_patience < 1:
            raise ValueError("invariance_weight and warmup_updates must be >= 0, diagnostics_every and inert_patience >= 1.")
        if fused not in (True, False, "auto"):
            raise ValueError(f"fused must be True, False or 'auto', got {fused!r}.")
        if not 0.0 <= critic_momentum < 1.0:
            raise ValueError(f"critic_momentum must be in [0, 1), got {critic_momentum}.")
        self.invariance_weight = invariance_weight
        self.critic_hidden = tuple(critic_hidden)
        self.critic_output_dim = critic_output_dim
        self.invariance = invariance
        self.invariance_steps = invariance_steps
        self.rollout_model_name = rollout_model
        self.detach_feedback = detach_feedback
        self.critic_update = critic_update
        self.temperature = temperature
        self.target_grad_ratio = target_grad_ratio
        self.max_invariance_weight = max_invariance_weight
        self.warmup_updates = warmup_updates
        self.variables = variables
        self.update_models = update_models
        self.fused = fused
        self.critic_momentum = critic_momentum
        self.diagnostics_every = diagnostics_every
        self.inert_threshold = inert_threshold
        self.inert_patience = inert_patience
        self.n_updates = 0
        self.weight = invariance_weight  # re-chosen at every measurement when target_grad_ratio is set
        #: The weights chosen at the last :data:`WEIGHT_RANGE_MEASUREMENTS` measurements (0 in the warm-up).
        self.recent_weights: deque[float] = deque(maxlen=WEIGHT_RANGE_MEASUREMENTS)
        self.inert_measurements = 0
        self.warned_inert = False

    @property
    def critic_input_dim(self) -> int:
        return self.obs_dim if self.invariance == "per_state" else 1 + self.obs_dim

    @property
    def uses_fused_pass(self) -> bool:
        """Whether both model steps run as one batched pass (``fused``; ``"auto"``: on a GPU or when compiled)."""
        return self.device.type == "cuda" or self.compile_model if self.fused == "auto" else bool(self.fused)

    @property
    def model_steps_per_update(self) -> float:
        return 1.0 if self.update_models == "both" else 0.5

    def _build(self) -> None:
        self.model_f = self.make_dynamics()
        self.model_h = self.make_dynamics()
        network = build_mlp(self.critic_input_dim, self.critic_hidden, self.critic_output_dim).to(self.device)
        critic_class = CRITIC_UPDATES[self.critic_update]
        extra = {"momentum": self.critic_momentum} if critic_class.takes_momentum else {}
        self.critic = network
        self.critic_rule: InvarianceCritic = critic_class(network, temperature=self.temperature, **extra)
        self.optimizer = self.make_optimizer([*self.model_f.parameters(), *self.model_h.parameters(), *network.parameters()])

    @property
    def rollout_model(self) -> RecurrentDynamics:
        return self.model_f if self.rollout_model_name == "f" else self.model_h

    def components(self) -> dict[str, nn.Module | th.optim.Optimizer]:
        return {"model_f": self.model_f, "model_h": self.model_h, **self.critic_rule.modules(), "optimizer": self.optimizer}

    def state_dict(self) -> dict[str, Any]:
        # the update count and the chosen weight travel with the weights, so a resumed run continues exactly
        return {
            **super().state_dict(),
            "schedule": {
                "n_updates": th.tensor(self.n_updates),
                "weight": th.tensor(self.weight, dtype=th.float64),
                "recent_weights": th.tensor(list(self.recent_weights), dtype=th.float64),
            },
        }

    def load_state_dict(self, state: dict[str, Any], strict: bool = True) -> None:
        state = dict(state)
        schedule = state.pop("schedule", None)  # absent in files saved before it existed
        super().load_state_dict(state, strict=strict)
        if schedule is not None:
            self.n_updates = int(schedule["n_updates"])
            if self.target_grad_ratio is not None:  # a chosen weight; a raw lambda comes from the constructor
                self.weight = float(schedule["weight"])
            self.recent_weights.clear()  # "recent_weights" is absent in files saved before the range was logged
            self.recent_weights.extend(float(weight) for weight in schedule.get("recent_weights", ()))

    def draw_variables(self) -> th.Tensor | int:
        """The state variables of one model step: an index (``"random"``) or a long tensor of indices."""
        if self.variables == "random":
            return int(th.randint(self.obs_dim, ()).item())
        if self.variables == "all" or self.variables >= self.obs_dim:
            return th.arange(self.obs_dim, device=self.device)
        return th.randperm(self.obs_dim, device=self.device)[: self.variables]

    def critic_inputs(self, predictions: th.Tensor, index: th.Tensor | int) -> th.Tensor:
        """
        The critic's input for the predicted states ``(T, batch, obs_dim)`` the term covers: the whole state
        (per state), the variables ``index`` (``(k, T, batch, 1 + obs_dim)``) or the single variable ``index``.
        """
        predictions = self.invariance_window(predictions)
        if self.invariance == "per_state":
            return predictions
        if isinstance(index, th.Tensor):
            return all_variables_critic_input(predictions, index)
        return variable_critic_input(predictions, index)

    def invariance_window(self, predictions: th.Tensor) -> th.Tensor:
        """The predicted steps ``(T, batch, obs_dim)`` the invariance term covers (see ``invariance_steps``)."""
        if self.invariance_steps == "first":
            return predictions[:1]
        if self.invariance_steps == "last":
            return predictions[-1:]
        return predictions

    def update(self, sample: WindowSampler) -> dict[str, float]:
        measure = self.n_updates % self.diagnostics_every == 0
        if self.update_models == "both" and self.uses_fused_pass:
            steps = self._fused_steps([sample(self.batch_size), sample(self.batch_size)], measure)
        elif self.update_models == "both":
            steps = [
                self._model_step(self.model_f, self.model_h, sample(self.batch_size), measure, "f"),
                self._model_step(self.model_h, self.model_f, sample(self.batch_size), False, "h"),
            ]
        else:
            chose_f = bool(th.randint(2, ()).item() == 0)
            chosen, other = (self.model_f, self.model_h) if chose_f else (self.model_h, self.model_f)
            steps = [self._model_step(chosen, other, sample(self.batch_size), measure, "f" if chose_f else "h")]
        self.n_updates += 1
        metrics = {key: sum(step[key] for step in steps) / len(steps) for key in steps[0] if not key.startswith("model_loss_")}
        for step in steps:  # a model's loss on the other model's minibatch, unless it took a step of its own (below)
            metrics.update({key: value for key, value in step.items() if key.startswith("model_loss_")})
        for name, step in zip(("f", "h") if len(steps) == 2 else (), steps):  # both stepped: each on its own minibatch
            metrics[f"model_loss_{name}"] = step[f"model_loss_{name}"]
        if measure:
            metrics.update(self.diagnostics)
        return metrics

    def _model_step(
        self, chosen: RecurrentDynamics, other: RecurrentDynamics, windows: TransitionWindows, measure: bool, name: str
    ) -> dict[str, float]:
        """One gradient step of ``chosen`` (and ``g``) on ``windows``; returns its metrics."""
        x0, horizon, actions, targets = windows.observations[0], windows.length, windows.actions, windows.observations[1:]
        index = self.draw_variables()
        predicted = chosen.rollout(x0, horizon, actions=actions, detach_feedback=self.detach_feedback).states[1:]
        with th.no_grad():
            other_predicted = other.rollout(x0, horizon, actions=actions).states[1:]
            other_inputs = self.critic_inputs(other_predicted, index)
        with th.set_grad_enabled(self.critic_rule.uses_other_graph):  # a graph on g only, for the critic's own loss
            critic_other = self.critic_rule.measure(other_inputs)  # the KL detaches it
        chosen_inputs = self.critic_inputs(predicted, index)
        critic_chosen = self.critic_rule.measure(chosen_inputs)
        mle = multistep_mse(predicted, targets)
        invariance = invariance_loss(critic_chosen, critic_other, self.temperature)
        if measure:
            self._measure(mle, invariance, list(chosen.parameters()), critic_chosen, critic_other)
        weight = 0.0 if self.n_updates < self.warmup_updates else self.weight
        loss = mle + weight * invariance
        critic_loss = self.critic_rule.critic_loss(chosen_inputs, other_inputs, critic_other)
        if critic_loss is not None:
            loss = loss + critic_loss
        if self.optimizer_step(loss, self.optimizer, list(chosen.parameters()), self.critic_rule.parameters()):
            self.critic_rule.after_step()
        with th.no_grad():
            other_mle = multistep_mse(other_predicted, targets).item()
            disagreement = ((predicted - other_predicted) ** 2).mean().item()
        other_name = "h" if name == "f" else "f"
        metrics = {
            "model_loss": mle.item(),
            f"model_loss_{name}": mle.item(),
            f"model_loss_{other_name}": other_mle,
            "invariance_loss": invariance.item(),
            "model_disagreement": disagreement,
        }
        if critic_loss is not None:
            metrics["invariance_critic_loss"] = critic_loss.item()
        return metrics


#: The variants that moved to the research shelf, for old imports and save files.
__getattr__ = moved_to_research(
    __name__,
    dict.fromkeys(
        ("LiteralInvariantModelTrainer", "LivingInvariantModelTrainer", "LITERAL_OPTIONS", "LIVING_OPTIONS"),
        "sb3_invariant_mbrl.research.trainers",
    ),
)
