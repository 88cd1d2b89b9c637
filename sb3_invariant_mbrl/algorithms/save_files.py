"""
What a save file holds, read before SB3's ``load()`` builds anything, so that a file of another algorithm is
refused with one line saying what it is and what loads it (rather than a policy of the wrong kind that fails
at ``learn()``, a list of parameter names, or a bare ``JSONDecodeError``).

A file is identified from its ``data`` entry (the JSON SB3 writes): a world model is there when ``horizon``
is (every SACSVG / TQCSVG file has it), and the critic is TQC's when ``top_quantiles_to_drop_per_net`` is.
"""

import io
import json
import pathlib
import zipfile
from dataclasses import dataclass
from typing import Any

from stable_baselines3.common.save_util import open_path


class SaveFileError(ValueError):
    """A save file that the class asked to load cannot load; the message says what it is and what loads it."""


@dataclass(frozen=True)
class SaveFileKind:
    """
    The algorithm a save file was written by, as far as its ``data`` tells.

    :param critic: ``"SAC"`` or ``"TQC"`` (the critic's kind), or None for another algorithm.
    :param world_model: Whether the file has SAC-SVG's world-model settings (a SACSVG / TQCSVG file).
    :param policy_module: The module of the saved policy class (for the message about another algorithm).
    """

    critic: str | None
    world_model: bool
    policy_module: str = ""

    def describe(self) -> str:
        """What the file is, in words."""
        if self.critic is None:
            return f"a save file of another algorithm (its policy comes from {self.policy_module or 'an unknown module'})"
        if self.world_model:
            return f"a {self.critic}SVG file (a world model with {self.critic} critics)"
        return (
            "a plain sb3-contrib TQC file (no world model)"
            if self.critic == "TQC"
            else "a plain SB3 SAC file (no world model)"
        )

    def loader(self) -> str:
        """The ``load`` that reads it."""
        if self.critic is None:
            return "the load() of the algorithm that saved it"
        if self.world_model:
            return f"{self.critic}SVG.load (or Invariant{self.critic}SVG.load)"
        return "sb3_contrib.TQC.load" if self.critic == "TQC" else "stable_baselines3.SAC.load"


def save_file_kind(data: dict[str, Any]) -> SaveFileKind:
    """Identify the algorithm of a save file from its ``data`` JSON (as a dict, not yet deserialized)."""
    policy_class = data.get("policy_class")
    policy_module = policy_class.get("__module__", "") if isinstance(policy_class, dict) else ""
    if "top_quantiles_to_drop_per_net" in data:
        critic: str | None = "TQC"
    elif "target_entropy" in data and "ent_coef" in data and "crossq" not in policy_module:
        critic = "SAC"
    else:
        critic = None
    return SaveFileKind(critic=critic, world_model="horizon" in data, policy_module=policy_module)


def read_archive(path: str | pathlib.Path | io.BufferedIOBase) -> tuple[dict[str, Any] | None, list[str]]:
    """
    The ``data`` entry of a save file as a dict of JSON values, and the names of the file's entries; ``(None, [])``
    where the file is not a zip archive, None where it has no ``data`` (SB3's own ``load()`` reports those). A stream
    is left where it was.

    :raises SaveFileError: where ``data`` is not valid JSON (a damaged or truncated file).
    """
    file = open_path(path, "r", verbose=0, suffix="zip")
    stream = isinstance(path, io.BufferedIOBase)
    position = file.tell() if stream else 0
    try:
        with zipfile.ZipFile(file) as archive:
            names = archive.namelist()
            text = archive.read("data").decode() if "data" in names else None
    except zipfile.BadZipFile:
        return None, []
    finally:
        if stream:
            file.seek(position)
        else:
            file.close()
    if text is None:
        return None, names
    try:
        return json.loads(text), names
    except json.JSONDecodeError as error:
        raise SaveFileError(
            f"{getattr(file, 'name', path)} is not a readable save file: its 'data' entry is not valid JSON ({error}); "
            "the file is damaged or truncated, so save the model again or use an intact copy."
        ) from None


def read_save_data(path: str | pathlib.Path | io.BufferedIOBase) -> dict[str, Any] | None:
    """The ``data`` entry of a save file (:func:`read_archive`'s first part)."""
    return read_archive(path)[0]


#: The world-model settings every SACSVG / TQCSVG file's ``data`` holds (the files before ``expansion_trust`` too):
#: without one, ``load()`` would build the world model from the constructor's default instead of what was saved.
WORLD_MODEL_SETTINGS = (
    "model_trainer_spec",
    "model_trainer_kwargs",
    "dynamics_kwargs",
    "model_learning_rate",
    "model_batch_size",
    "model_max_grad_norm",
    "model_gradient_steps",
    "model_horizon",
)

#: The archive entry that holds the world model's weights (``horizon > 0``), and its name in files saved before the
#: world model was one object (``model_trainer.pth`` beside the heads'; ``upgrade_legacy_parameters`` reads them).
WORLD_MODEL_ENTRIES = ("world_model.pth", "model_trainer.pth")


def check_loadable(path: str | pathlib.Path | io.BufferedIOBase, algorithm: type) -> dict[str, Any] | None:
    """
    Refuse, with one line, a save file that ``algorithm.load`` (a SACSVG or TQCSVG class) cannot read; return its
    ``data`` (:func:`read_save_data`).

    :param path: The file (path or stream), as given to ``load()``.
    :param algorithm: The class whose ``load()`` was called; its ``base_name`` is the critic it needs.
    :raises SaveFileError: for a damaged file (its ``data`` unreadable, without a :data:`WORLD_MODEL_SETTINGS`
        entry, or with a world model but none of :data:`WORLD_MODEL_ENTRIES`), or a file of another algorithm.
    """
    data, entries = read_archive(path)
    if data is None:
        return None
    kind = save_file_kind(data)
    if kind.world_model and kind.critic == algorithm.base_name:
        missing = [name for name in WORLD_MODEL_SETTINGS if name not in data]
        if missing:
            lacks = f"its 'data' entry lacks {missing}, so its world model cannot be rebuilt as saved"
        elif data.get("horizon", 0) and not set(WORLD_MODEL_ENTRIES) & set(entries):
            lacks = f"it has no {WORLD_MODEL_ENTRIES[0]} entry, so its world model's weights are not there"
        else:
            return data
        raise SaveFileError(
            f"{getattr(path, 'name', path)} is a damaged {kind.critic}SVG file: {lacks}; save the model again or use an "
            "intact copy."
        )
    raise SaveFileError(
        f"{getattr(path, 'name', path)} is {kind.describe()}, which {algorithm.__name__}.load cannot read: "
        f"load it with {kind.loader()}."
    )
