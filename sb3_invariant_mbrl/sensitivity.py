"""
Which inputs a dynamics model uses: the mean absolute input Jacobian of its one-step prediction.

``S[i, j]`` is the mean over windows of ``|d y_i / d u_j|``, where ``u = [normalized x0, action]`` and ``y`` is the
predicted normalized next state (``of="state"``) or the predicted change ``x1 - x0`` (``of="change"``). The
model predicts deltas, so the state's Jacobian carries an identity that the change's does not: use ``"state"``
to score reliance on parents (the identity belongs to the parent) and ``"change"`` to look at what the network
learned. The offline ``parents`` command and :class:`~sb3_invariant_mbrl.callbacks.ModelTestErrorCallback`
draw ``S`` as a heat map with :func:`draw_sensitivity`.
"""

from typing import Any, Literal

import numpy as np
import torch as th

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.world_model.dynamics import DynamicsModel
from sb3_invariant_mbrl.world_model.normalizer import RunningNormalizer

SensitivityOf = Literal["state", "change"]


def input_sensitivity(
    dynamics: DynamicsModel, windows: TransitionWindows, normalizer: RunningNormalizer, of: SensitivityOf = "state"
) -> np.ndarray:
    """
    ``(obs_dim, obs_dim + action_dim)``: the mean over windows of ``|d y_i / d u_j|`` (see the module docstring),
    from the first transition of each window.

    :param of: ``"state"``: ``y`` is the predicted normalized next state; ``"change"``: the predicted change.
    """
    if of not in ("state", "change"):
        raise ValueError(f"of must be 'state' or 'change', got {of!r}.")
    device = normalizer.mean.device
    with th.enable_grad():
        x0 = normalizer.normalize(windows.observations[0].to(device)).detach().requires_grad_(True)
        action = windows.actions[0].to(device).detach().requires_grad_(True)
        predicted = dynamics.rollout(x0, 1, actions=action[None]).states[1]
        if of == "change":
            predicted = predicted - x0
        rows = []
        for i in range(predicted.shape[-1]):
            grad_x, grad_a = th.autograd.grad(predicted[:, i].sum(), (x0, action), retain_graph=True, allow_unused=True)
            grad_x = th.zeros_like(x0) if grad_x is None else grad_x
            grad_a = th.zeros_like(action) if grad_a is None else grad_a
            rows.append(th.cat([grad_x, grad_a], dim=-1).abs().mean(dim=0))
    return th.stack(rows).detach().cpu().numpy()


def color_limits(*matrices: np.ndarray, decades: float = 3.0) -> tuple[float, float]:
    """A shared logarithmic colour range: from ``decades`` orders of magnitude below the largest entry up to it."""
    top = max(float(np.max(matrix)) for matrix in matrices)
    top = top if top > 0 else 1.0
    return top * 10.0**-decades, top


def draw_sensitivity(
    axis: Any, matrix: np.ndarray, obs_dim: int, title: str = "", limits: tuple[float, float] | None = None
) -> Any:
    """
    Draw ``matrix`` on a matplotlib axis as a heat map on a log colour scale (predicted variable down, input
    across), with a line between the state inputs and the actions. Returns the image, for a colour bar.
    """
    from matplotlib.colors import LogNorm

    low, high = limits or color_limits(matrix)
    image = axis.imshow(
        np.clip(matrix, low, high), norm=LogNorm(vmin=low, vmax=high), cmap="viridis", aspect="auto", interpolation="nearest"
    )
    if matrix.shape[1] > obs_dim:
        axis.axvline(obs_dim - 0.5, color="white", linewidth=1.0)
    axis.set_xlabel(f"input j (state 0..{obs_dim - 1}, then actions)")
    axis.set_ylabel("predicted variable i")
    if title:
        axis.set_title(title)
    return image


def sensitivity_image(matrix: np.ndarray, obs_dim: int, title: str = "") -> np.ndarray:
    """
    The heat map of :func:`draw_sensitivity` with its colour bar, rendered to an ``(H, W, 3)`` uint8 array (a TensorBoard
    image).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(5.0, 4.0), dpi=80)
    figure.colorbar(draw_sensitivity(axis, matrix, obs_dim, title), ax=axis, label="mean |d y_i / d u_j|")
    figure.tight_layout()
    figure.canvas.draw()
    pixels = np.asarray(figure.canvas.buffer_rgba())[..., :3].copy()
    plt.close(figure)
    return pixels
