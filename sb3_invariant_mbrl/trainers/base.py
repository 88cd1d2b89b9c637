"""The ``ModelTrainer`` interface: how a dynamics model is fit, behind one small API that SACSVG calls."""

import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from typing import Any, ClassVar

import torch as th
from torch import nn

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.compilation import CompiledFunction
from sb3_invariant_mbrl.option_checks import model_options
from sb3_invariant_mbrl.world_model.dynamics import DynamicsModel, RecurrentDynamics

#: ``sample(batch_size) -> windows``: normalized windows of real transitions, drawn afresh on every call.
WindowSampler = Callable[[int], TransitionWindows]

#: The SAC-SVG reference's settings of a dynamics-model fit: the one home of these defaults (every trainer's,
#: the algorithms' when ``model_learning_rate`` / ``model_batch_size`` / ``model_max_grad_norm`` are not given,
#: and the ``"paper"`` preset's model batch size).
REFERENCE_LEARNING_RATE = 1e-3
REFERENCE_BATCH_SIZE = 512
REFERENCE_MAX_GRAD_NORM = 1.0


class ModelTrainer(ABC):
    """
    Owns one or more dynamics models and their optimizers and fits them to windows of real data.

    The algorithm only calls :meth:`setup` once, :meth:`update` every model gradient step, reads
    :attr:`rollout_model` (the model the actor rolls through) and saves :meth:`state_dict`; it never
    knows how the fit is done. A subclass implements :meth:`_build`, :meth:`update`, :attr:`rollout_model`
    and :meth:`components`. Pass a subclass, or an instance that has not been set up, as ``model_trainer``.

    :param dynamics_kwargs: Keyword arguments of :class:`RecurrentDynamics` (sizes of the model).
    :param learning_rate: Adam learning rate of the dynamics model(s) (reference: 1e-3).
    :param batch_size: Windows per model update (reference: 512).
    :param max_grad_norm: Gradient-norm clip of each model update (reference: 1.0).
    :param compile_model: Compile the model loss with ``torch.compile`` (see :mod:`sb3_invariant_mbrl.compilation`;
        falls back to eager with a warning where compilation is unavailable). Off by default.
    """

    #: Per preset name (``SACSVG(preset=...)``), the trainer's own keyword arguments that preset sets (e.g. the
    #: invariant trainer's critic sizes); an explicit ``model_trainer_kwargs`` key wins.
    preset_kwargs: ClassVar[dict[str, dict[str, Any]]] = {}

    def __init__(
        self,
        dynamics_kwargs: dict[str, Any] | None = None,
        learning_rate: float = REFERENCE_LEARNING_RATE,
        batch_size: int = REFERENCE_BATCH_SIZE,
        max_grad_norm: float = REFERENCE_MAX_GRAD_NORM,
        compile_model: bool = False,
    ) -> None:
        self.dynamics_kwargs = dict(dynamics_kwargs or {})
        self.check_dynamics_kwargs(self.dynamics_kwargs)
        self.learning_rate = learning_rate
        self.batch_size = batch_size
        self.max_grad_norm = max_grad_norm
        self.compile_model = compile_model
        self._compiled: dict[str, Callable[..., Any]] = {}
        self.obs_dim = 0
        self.action_dim = 0
        self.device = th.device("cpu")
        self.skipped_updates = 0
        self.is_setup = False
        #: The latest measured diagnostics (name -> value), logged by ``ModelTestErrorCallback``; none by default.
        self.diagnostics: dict[str, float] = {}
        #: How many real transitions the windows are drawn from (:meth:`set_data_size`); None when not told.
        self.data_size: int | None = None

    def setup(self, obs_dim: int, action_dim: int, device: th.device | str = "cpu") -> None:
        """Build the models and optimizers for the given sizes, on ``device``."""
        self.obs_dim, self.action_dim, self.device = obs_dim, action_dim, th.device(device)
        self._build()
        self.is_setup = True

    def set_data_size(self, transitions: int) -> None:
        """
        Tell the trainer how many real transitions its windows are drawn from (SACSVG does before every ``train()``,
        the offline fits before fitting): the seam for a fit that depends on the data size, such as a parent test whose
        power grows with the data (issue 40). The built-in trainers only keep it, in :attr:`data_size`.
        """
        self.data_size = int(transitions)

    def check_setup(self, what: str) -> None:
        """Refuse, in one line, a use of ``what`` (a method or property) before :meth:`setup` built the models."""
        if not self.is_setup:
            raise ValueError(
                f"{type(self).__name__}.{what} needs the trainer set up: call setup(obs_dim, action_dim) first (SACSVG, "
                "WorldModel and the offline commands do)."
            )

    @classmethod
    def check_dynamics_kwargs(cls, dynamics_kwargs: Mapping[str, Any]) -> None:
        """
        Refuse, in one line, ``dynamics_kwargs`` the trainer's model does not take (here :class:`RecurrentDynamics`'
        sizes); called when the trainer is constructed, so a wrong key fails before anything is built.
        """
        accepted = model_options(RecurrentDynamics)
        unknown = sorted(set(dynamics_kwargs) - set(accepted))
        if unknown:
            hint = " ('hidden' sizes the factored models: model_trainer='causal' or 'factored')" if "hidden" in unknown else ""
            raise ValueError(
                f"dynamics_kwargs {unknown} are not options of {cls.__name__}'s RecurrentDynamics (its options: "
                f"{accepted}){hint}."
            )

    @classmethod
    def ignored_dynamics_kwargs(cls, dynamics_kwargs: Mapping[str, Any]) -> list[str]:
        """The keys of ``dynamics_kwargs`` the trainer's models do not use (the algorithms warn about those given)."""
        return []

    @abstractmethod
    def _build(self) -> None:
        """Create the models and optimizers (called by :meth:`setup`)."""

    @abstractmethod
    def update(self, sample: WindowSampler) -> dict[str, float]:
        """One optimization step of the model(s); returns metrics named as they should be logged."""

    @property
    @abstractmethod
    def rollout_model(self) -> DynamicsModel:
        """The dynamics model the actor's value expansion rolls through."""

    @abstractmethod
    def components(self) -> dict[str, nn.Module | th.optim.Optimizer]:
        """Every module and optimizer whose state must survive save/load, by a stable name."""

    def dynamics_models(self) -> dict[str, DynamicsModel]:
        """Every dynamics model the trainer fits, by name (model-error measurements score each)."""
        return {name: part for name, part in self.components().items() if isinstance(part, DynamicsModel)}

    def enable_compilation(self) -> None:
        """Turn ``compile_model`` on (SACSVG's ``compile_model=True`` does it for its trainer)."""
        self.compile_model = True

    def compiled(self, function: Callable[..., Any], name: str) -> Callable[..., Any]:
        """``function`` itself, or its compiled version (made once per ``name``) when ``compile_model`` is on."""
        if not self.compile_model:
            return function
        if name not in self._compiled:
            self._compiled[name] = CompiledFunction(function, self.device, name)
        return self._compiled[name]

    def make_dynamics(self) -> RecurrentDynamics:
        """A freshly, independently initialized dynamics model of the configured size."""
        return RecurrentDynamics(self.obs_dim, self.action_dim, **self.dynamics_kwargs).to(self.device)

    def make_optimizer(self, parameters: Iterable[nn.Parameter]) -> th.optim.Adam:
        return th.optim.Adam(parameters, lr=self.learning_rate)

    @property
    def model_steps_per_update(self) -> float:
        """Gradient steps each dynamics model takes per :meth:`update` call, on average (1 unless overridden)."""
        return 1.0

    def optimizer_step(
        self, loss: th.Tensor, optimizer: th.optim.Optimizer, parameters: list[nn.Parameter], *more_groups: list[nn.Parameter]
    ) -> bool:
        """
        Backpropagate ``loss`` and step ``optimizer`` with gradient-norm clipping, unless the loss or the
        gradient is not finite: then the update is skipped with a warning and the weights stay untouched.

        :param parameters: The parameters clipped together to ``max_grad_norm``.
        :param more_groups: Further parameter groups, each clipped to ``max_grad_norm`` on its own.

        :return: Whether the step was taken.
        """
        optimizer.zero_grad(set_to_none=True)
        if not th.isfinite(loss):
            return self._skip(optimizer, f"non-finite model loss ({loss.item()})")
        loss.backward()
        return self.clipped_step(optimizer, parameters, *more_groups)

    def clipped_step(
        self, optimizer: th.optim.Optimizer, parameters: list[nn.Parameter], *more_groups: list[nn.Parameter]
    ) -> bool:
        """
        Step ``optimizer`` on the gradients already in ``.grad``, each group clipped to ``max_grad_norm`` on its
        own, unless a gradient is not finite (then the step is skipped with a warning). Returns whether it stepped.
        """
        grad_norms = [nn.utils.clip_grad_norm_(group, self.max_grad_norm) for group in (parameters, *more_groups) if group]
        if not all(th.isfinite(norm) for norm in grad_norms):
            return self._skip(optimizer, "non-finite model gradient")
        optimizer.step()
        return True

    def _skip(self, optimizer: th.optim.Optimizer, reason: str) -> bool:
        optimizer.zero_grad(set_to_none=True)
        self.skipped_updates += 1
        warnings.warn(
            f"{type(self).__name__}: skipped a model update because of a {reason}; weights unchanged.",
            RuntimeWarning,
            stacklevel=3,
        )
        return False

    def state_dict(self) -> dict[str, Any]:
        """State of every component, in a form SB3 saves and loads with ``weights_only=True``."""
        return {name: part.state_dict() for name, part in self.components().items()}

    def load_state_dict(self, state: dict[str, Any], strict: bool = True) -> None:
        load_part_states(type(self).__name__, self.components(), state, strict)


def load_part_states(owner: str, parts: dict[str, Any], state: dict[str, Any], strict: bool = True) -> None:
    """
    Load ``state[name]`` into each of ``parts`` (modules, trainers, optimizers) by name; ``strict`` requires exactly
    their names (and of a module or trainer, its own), else only the parts present are loaded.

    :param owner: Whose state it is, for the error.
    """
    if strict and set(state) != set(parts):
        raise ValueError(
            f"{owner} state has parts {sorted(state)}, expected {sorted(parts)}: the saved state is damaged, or was saved "
            "by another trainer."
        )
    for name, part in parts.items():
        if name not in state:
            continue
        if isinstance(part, (nn.Module, ModelTrainer)):
            try:
                part.load_state_dict(state[name], strict=strict)
            except RuntimeError as error:  # torch lists the missing and unexpected keys over several lines
                raise ValueError(
                    f"{owner} part {name!r} does not fit its saved state: {' '.join(str(error).split())}"
                ) from None
        else:  # an optimizer
            part.load_state_dict(state[name])
