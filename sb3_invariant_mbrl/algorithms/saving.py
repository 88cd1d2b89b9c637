"""
How SACSVG and TQCSVG go into a save file and come back: SB3's ``load`` with the constructor's overrides, the
attributes left out of the saved data, the world model saved as one state dict, and the key shim that lets files
saved before the world model was one object load. What a file holds, read before any of this, is ``save_files``.
"""

import copy
import io
import pathlib
import warnings
from typing import Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv

from sb3_invariant_mbrl.algorithms.save_files import check_loadable
from sb3_invariant_mbrl.compilation import COMPILED_METHODS
from sb3_invariant_mbrl.learned_world_model import upgrade_legacy_parameters
from sb3_invariant_mbrl.trainers import TRAINERS, ModelTrainer

SelfSaveLoad = TypeVar("SelfSaveLoad", bound="SaveLoadMixin")

#: Settings that files saved before the setting existed lack, with the value those models were trained with (the
#: constructor would fill the preset's, which may differ: the trust rule became the presets' default later).
SETTINGS_BEFORE_THEY_EXISTED: dict[str, Any] = {"expansion_trust": None, "expansion_trust_kwargs": {}}


def with_trainer_hint(error: Exception, data: dict[str, Any] | None, overrides: list[str]) -> Exception:
    """
    ``error`` of a ``load()`` given ``model_trainer`` or ``model_trainer_kwargs`` (``overrides``, as the attributes they
    set), with what to do added to its message: the saved world-model state fits the trainer it was saved with.
    """
    if not overrides or type(error) not in (TypeError, ValueError):
        return error
    given = " and ".join(name.replace("_spec", "") for name in overrides)
    saved = (
        "" if data is None else f" (model_trainer={data.get('model_trainer_spec')!r}, {data.get('model_trainer_kwargs')!r})"
    )
    return type(error)(
        f"{str(error).rstrip('.')}. load() was given {given}: the saved world model fits only the trainer it was "
        f"saved with{saved}; leave {given} out to load it as saved."
    )


def warn_about_another_trainer(cls: type, model: Any) -> None:
    """
    Warn where a variant whose default trainer is not MLE (``InvariantSACSVG``, ``InvariantTQCSVG``: their
    ``default_model_trainer``) loaded a file whose trainer is not of that kind: the model keeps the saved trainer.
    """
    default = getattr(cls, "default_model_trainer", "mle")
    trainer = model.model_trainer
    if default == "mle" or trainer is None or isinstance(trainer, TRAINERS[default]):
        return
    warnings.warn(
        f"{cls.__name__}.load: this file's world model is fit by {type(trainer).__name__}, not the {default!r} trainer "
        f"{cls.__name__} stands for; the model keeps the saved trainer. Load it with the base class's load (e.g. "
        "SACSVG.load) to say so.",
        UserWarning,
        stacklevel=3,
    )


class SaveLoadMixin:
    """
    The save/load side of :class:`~sb3_invariant_mbrl.algorithms.world_model_mixin.WorldModelMixin` (its first
    base, so it goes before the SB3 algorithm): overrides of SB3's ``load``, ``_excluded_save_params``,
    ``_get_torch_save_params`` and ``set_parameters``.
    """

    #: The SB3 algorithm whose critic the class has: the save files its ``load`` reads (``check_loadable``).
    base_name: ClassVar[str]

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfSaveLoad],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfSaveLoad:
        """
        See SB3's ``load``. Overrides in ``kwargs`` take effect as constructor arguments would, ``target_entropy``
        and ``model_trainer`` included (the saved state of the world model must fit the trainer given).
        """
        data = check_loadable(path, cls)  # a file of another algorithm, or a damaged one: one line saying what it is
        missing = {} if data is None else {k: v for k, v in SETTINGS_BEFORE_THEY_EXISTED.items() if k not in data}
        for key, value in missing.items():
            kwargs.setdefault(key, copy.deepcopy(value))
        if "target_entropy" in kwargs:
            kwargs["_target_entropy_spec"] = kwargs.pop("target_entropy")
        if "model_trainer" in kwargs:
            spec = kwargs.pop("model_trainer")
            kwargs["model_trainer_spec"] = copy.deepcopy(spec) if isinstance(spec, ModelTrainer) else spec
        trainer_overrides = sorted({"model_trainer_spec", "model_trainer_kwargs"} & set(kwargs))
        try:
            model = super().load(
                path,
                env=env,
                device=device,
                custom_objects=custom_objects,
                print_system_info=print_system_info,
                force_reset=force_reset,
                **kwargs,
            )
        except KeyError as error:
            # SB3 answers a ValueError of set_parameters (e.g. a trainer whose parts differ) with a KeyError of its
            # DQN compatibility patch; surface the original
            if isinstance(error.__context__, ValueError):
                raise with_trainer_hint(error.__context__, data, trainer_overrides) from None
            raise
        except (TypeError, ValueError) as error:
            raise with_trainer_hint(error, data, trainer_overrides) from None
        warn_about_another_trainer(cls, model)
        return model

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "world_model",
            "obs_normalizer",
            "_input_statistics",
            "phase_timer",
            "expansion_trust_rule",
            *COMPILED_METHODS,
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "obs_normalizer" if self.world_model is None else "world_model"], variables

    def set_parameters(
        self, load_path_or_dict: str | dict[str, Any], exact_match: bool = True, device: th.device | str = "auto"
    ) -> None:
        """See SB3's ``set_parameters``; files saved before the world model was one object load too."""
        if not isinstance(load_path_or_dict, dict):
            _, load_path_or_dict, _ = load_from_zip_file(load_path_or_dict, device=device, load_data=False)  # type: ignore[assignment]
        super().set_parameters(upgrade_legacy_parameters(load_path_or_dict), exact_match=exact_match, device=device)  # type: ignore[arg-type]
