"""
Saved replay buffers -> model-error tables and figures, without any environment interaction.

``python -m sb3_invariant_mbrl.offline {collect,evaluate,mask,shift,parents}``; the first steps as functions:
:func:`collect_buffer`, :func:`load_replay_buffer`, :func:`evaluate_trainers` and :func:`mask_experiment`.
Minari datasets (``pip install -e '.[minari]'`` from a clone): :func:`load_offline_data` reads a buffer file or a
Minari dataset, :func:`write_minari_dataset` writes a buffer as one.
"""

from sb3_invariant_mbrl.offline.collect import collect_buffer
from sb3_invariant_mbrl.offline.evaluate import EVALUATE_FIELDS, FitConfig, evaluate_trainers
from sb3_invariant_mbrl.offline.mask import (
    HUMANOID_SCHEMES,
    MASK_FIELDS,
    MaskedMLEModelTrainer,
    joint_observation_indices,
    mask_experiment,
)
from sb3_invariant_mbrl.offline.minari_io import (
    MinariDatasetError,
    load_minari_dataset,
    load_offline_data,
    write_minari_dataset,
)
from sb3_invariant_mbrl.offline.replay import ReplayBufferError, load_replay_buffer, summarize, time_split
from sb3_invariant_mbrl.offline.report import markdown_table, plot_error_curves, read_csv, write_csv

__all__ = [
    "EVALUATE_FIELDS",
    "HUMANOID_SCHEMES",
    "MASK_FIELDS",
    "FitConfig",
    "MaskedMLEModelTrainer",
    "MinariDatasetError",
    "ReplayBufferError",
    "collect_buffer",
    "evaluate_trainers",
    "joint_observation_indices",
    "load_minari_dataset",
    "load_offline_data",
    "load_replay_buffer",
    "mask_experiment",
    "markdown_table",
    "plot_error_curves",
    "read_csv",
    "summarize",
    "time_split",
    "write_csv",
    "write_minari_dataset",
]
