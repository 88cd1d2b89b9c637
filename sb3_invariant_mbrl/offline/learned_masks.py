"""
The causal trainer's learned parent masks in ``offline parents``: kept per fit beside the sensitivity matrices (in
``<output stem>_masks.npz``, under the same run keys), drawn as maps of the share of seeds that keep each edge, and
scored against the trainer's ``reference_mask`` where one was given (precision, recall and F1 of the learned edges).
"""

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from sb3_invariant_mbrl.offline.parents import load_runs, run_label, save_runs
from sb3_invariant_mbrl.trainers import ModelTrainer
from sb3_invariant_mbrl.trainers.causal import CausalModelTrainer, edge_agreement

#: Suffix of a label's ground-truth mask in the masks file.
REFERENCE_SUFFIX = "__reference"


def masks_path(output: str | Path) -> Path:
    """Where the masks of the fits recorded in ``output`` are kept."""
    output = Path(output)
    return output.with_name(output.stem + "_masks.npz")


def record_mask(masks: dict[str, np.ndarray], key: str, trainer: ModelTrainer) -> bool:
    """Add ``trainer``'s learned mask (and its reference, if any) under ``key``; False for a trainer without a mask."""
    if not isinstance(trainer, CausalModelTrainer):
        return False
    masks[key] = trainer.parent_mask()
    if trainer.reference is not None:
        masks[run_label(key) + REFERENCE_SUFFIX] = trainer.reference
    return True


def load_masks(output: str | Path) -> dict[str, np.ndarray]:
    return load_runs(masks_path(output))


def save_masks(output: str | Path, masks: Mapping[str, np.ndarray]) -> Path:
    return save_runs(masks_path(output), masks)


def summarize_masks(masks: Mapping[str, np.ndarray]) -> tuple[dict[str, np.ndarray], list[str]]:
    """
    Per trainer label, the share of its fits that keep each edge, and one printed line per label: its mean number
    of edges and, where a reference mask is stored, the mean precision, recall and F1 over its fits.
    """
    fits: dict[str, list[np.ndarray]] = {}
    for key, mask in masks.items():
        if not key.endswith(REFERENCE_SUFFIX):
            fits.setdefault(run_label(key), []).append(mask.astype(bool))
    shares, lines = {}, []
    for label, found in fits.items():
        shares[label] = np.mean(found, axis=0)
        line = f"{label}: learned parent mask over {len(found)} fits, {np.mean([m.sum() for m in found]):.1f} edges"
        reference = masks.get(label + REFERENCE_SUFFIX)
        if reference is not None:
            scores = [edge_agreement(mask, reference.astype(bool)) for mask in found]
            line += ", " + ", ".join(
                f"{name} {np.mean([s[name] for s in scores]):.3f}" for name in ("precision", "recall", "f1")
            )
        lines.append(line)
    return shares, lines


def plot_masks(shares: Mapping[str, np.ndarray], path: str | Path, obs_dim: int) -> Path:
    """One map per trainer label, side by side: the share of fits keeping each edge (inputs: states, then actions)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(shares), figsize=(3.2 * len(shares) + 1.0, 3.2), squeeze=False)
    image = None
    for axis, (label, share) in zip(axes[0], shares.items()):
        image = axis.imshow(share, vmin=0.0, vmax=1.0, cmap="Greys", aspect="auto")
        axis.axvline(obs_dim - 0.5, color="tab:red", linewidth=1.0)
        axis.set(title=label, xlabel="input (states | actions)", ylabel="predicted state variable")
    figure.colorbar(image, ax=axes[0, -1], label="share of fits keeping the edge")
    figure.suptitle("learned parent masks")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(figure)
    return path


def mask_figure_path(figure: str | Path) -> Path:
    """The masks' figure, beside the sensitivity figure ``figure``."""
    figure = Path(figure)
    return figure.with_name(f"{figure.stem}_masks{figure.suffix}")


def report_masks(masks: Mapping[str, np.ndarray], figure: str | Path, obs_dim: int) -> list[Path]:
    """Print :func:`summarize_masks`'s lines and draw the maps beside ``figure``; the paths written (none without masks)."""
    if not masks:
        return []
    shares, lines = summarize_masks(masks)
    for line in lines:
        print(line)
    return [plot_masks(shares, mask_figure_path(figure), obs_dim)]
