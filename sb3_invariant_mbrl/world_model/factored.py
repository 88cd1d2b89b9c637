"""
A factored delta dynamics model: one small MLP per predicted state variable, each reading ``[x_t, u_t]`` through
a binary parent mask, all of them run as one batched pass (one ``baddbmm`` per layer, as :mod:`stacked`).

``x_{t+1}[i] = x_t[i] + f_i(mask[i] * [x_t, u_t])``. A masked input is set to 0 (its mean, on normalized
states) before ``f_i`` sees it, so ``f_i``'s output cannot depend on it. The model is memoryless: its hidden state
is an empty tensor, so the shared :meth:`DynamicsModel.rollout` steps it like any other dynamics model.
"""

from collections.abc import Sequence

import numpy as np
import torch as th
from torch import nn

from sb3_invariant_mbrl.world_model.dynamics import DynamicsModel
from sb3_invariant_mbrl.world_model.mlp import concat_state_action

#: With the parent mask alone (no extra mask), the first layer multiplies only each variable's kept inputs when the
#: widest row keeps at most this share of them (the same sums as the dense product with masked rows zeroed). Wider, the
#: gather costs what it saves (research/causal_model.md, "On wide observations it is not cheap").
SPARSE_FIRST_LAYER_SHARE = 0.1


class FactoredDynamics(DynamicsModel):
    """
    One MLP per state variable (widths ``hidden``, one output), predicting that variable's delta on normalized
    states from its parents among ``[state, action]``.

    The parent mask is the registered buffer ``parent_mask`` (``(obs_dim, obs_dim + action_dim)``, 0/1 floats; row
    ``i`` is the inputs variable ``i`` reads), so it is saved and loaded with the state dict. It starts dense.

    :param obs_dim: Size of the observation vector (the number of per-variable networks).
    :param action_dim: Size of the action vector.
    :param hidden: Hidden widths of each variable's MLP. The default ``(32, 32)`` keeps one update of the causal
        trainer within 2x an MLE update at the CPU preset's size (research/causal_model.md, "Cost per update").
    :param activation: Activation class after every hidden layer.
    :param mask_indicators: Each network also reads its mask bits (through first-layer weights of their own), so
        an input dropped during discovery is told apart from an input whose value is 0. With a fixed mask the bits
        are constants, folded into the first layer's bias.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (32, 32),
        activation: type[nn.Module] = nn.ReLU,
        mask_indicators: bool = True,
    ) -> None:
        super().__init__()
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.n_inputs = obs_dim + action_dim
        widths = [self.n_inputs, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(widths[:-1], widths[1:]):
            weight = th.empty(obs_dim, fan_in, fan_out)
            for i in range(obs_dim):  # orthogonal per variable, as nn.Linear's (out, in) weight in orthogonal_init_
                weight[i] = nn.init.orthogonal_(th.empty(fan_out, fan_in)).T
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(th.zeros(obs_dim, 1, fan_out)))
        self.activation = activation()
        self.register_buffer("parent_mask", th.ones(obs_dim, self.n_inputs))
        self.indicator_weight = (
            nn.Parameter(th.zeros(obs_dim, self.n_inputs, widths[1])) if mask_indicators and len(widths) > 2 else None
        )
        self._kept_key: tuple[int, int] | None = None
        self._kept: th.Tensor | None = None

    def set_parent_mask(self, mask: np.ndarray | th.Tensor) -> None:
        """Replace the parent mask by ``mask`` (``(obs_dim, obs_dim + action_dim)``, boolean or 0/1)."""
        mask = th.as_tensor(np.asarray(mask, dtype=np.float32) if not isinstance(mask, th.Tensor) else mask)
        if tuple(mask.shape) != tuple(self.parent_mask.shape):
            raise ValueError(
                f"A parent mask of this model has shape {tuple(self.parent_mask.shape)} (state variables x [state, action]), "
                f"got {tuple(mask.shape)}."
            )
        self.parent_mask.copy_((mask != 0).to(self.parent_mask))

    @th.compiler.disable  # a host-side choice, cached: compiled code calls it as it is, without tracing the sync
    def kept_inputs(self) -> th.Tensor | None:
        """
        Per variable, the columns of ``[x, u]`` its parent mask keeps, ``(obs_dim, K)`` with ``K`` the widest row's
        count, padded with ``obs_dim + action_dim`` (an appended zero input); None when that row keeps more than
        :data:`SPARSE_FIRST_LAYER_SHARE` of the inputs (the dense product is then as cheap). Cached until the mask
        changes (``set_parent_mask``, ``load_state_dict``, a move to another device).
        """
        key = (self.parent_mask._version, self.parent_mask.data_ptr())
        if key != self._kept_key:
            keep = self.parent_mask != 0
            width = int(keep.sum(dim=1).max())
            if width > SPARSE_FIRST_LAYER_SHARE * self.n_inputs:
                self._kept = None
            else:
                order = th.argsort((~keep).to(th.int8), dim=1, stable=True)[:, : max(width, 1)]  # kept columns first
                self._kept = th.where(th.gather(keep, 1, order), order, th.full_like(order, self.n_inputs))
            self._kept_key = key
        return self._kept

    def delta(self, inputs: th.Tensor, input_mask: th.Tensor | None = None) -> th.Tensor:
        """
        The predicted deltas ``f_i(mask[i] * inputs)`` for every variable ``i``.

        :param inputs: ``[x, u]``, ``(..., obs_dim + action_dim)``.
        :param input_mask: An extra mask multiplied into the parent mask (random drops or gates during discovery),
            broadcastable to ``(obs_dim, ..., obs_dim + action_dim)``.
        :return: ``(..., obs_dim)``.
        """
        lead = inputs.shape[:-1]
        weights, biases = list(self.weights), list(self.biases)
        indicator_term = None
        if input_mask is None:
            kept = self.kept_inputs()
            if kept is None:  # the parent mask zeroes the first layer's rows of the masked inputs: the same product
                weights[0] = weights[0] * self.parent_mask.unsqueeze(-1)
                x = inputs.reshape(1, -1, self.n_inputs).expand(self.obs_dim, -1, -1)
            else:  # each variable's kept inputs only; a pad reads an appended zero, so its weight row never counts
                flat = inputs.reshape(-1, self.n_inputs)
                x = th.cat([flat, flat.new_zeros(flat.shape[0], 1)], dim=1)[:, kept].permute(1, 0, 2)  # (obs_dim, N, K)
                rows = kept.clamp_max(self.n_inputs - 1).unsqueeze(-1).expand(-1, -1, weights[0].shape[-1])
                weights[0] = th.gather(weights[0], 1, rows)
            if self.indicator_weight is not None:
                biases[0] = th.baddbmm(biases[0], self.parent_mask.unsqueeze(1), self.indicator_weight)
        else:
            mask = self.parent_mask.view(self.obs_dim, *([1] * len(lead)), self.n_inputs) * input_mask
            x = (inputs.unsqueeze(0) * mask).reshape(self.obs_dim, -1, self.n_inputs)
            if self.indicator_weight is not None:  # on the mask's own shape (one per window), broadcast afterwards
                term = th.bmm(mask.reshape(self.obs_dim, -1, self.n_inputs), self.indicator_weight)
                indicator_term = term.view(*mask.shape[:-1], term.shape[-1])
        last = len(weights) - 1
        for layer, (weight, bias) in enumerate(zip(weights, biases)):
            x = th.baddbmm(bias, x, weight)
            if indicator_term is not None and layer == 0:
                x = (x.view(self.obs_dim, *lead, x.shape[-1]) + indicator_term).view(self.obs_dim, -1, x.shape[-1])
            if layer < last:
                x = self.activation(x)
        return x.squeeze(-1).transpose(0, 1).reshape(*lead, self.obs_dim)

    def predict(self, states: th.Tensor, actions: th.Tensor, input_mask: th.Tensor | None = None) -> th.Tensor:
        """``x + delta([x, u])``: the next normalized states (see :meth:`delta` for ``input_mask``)."""
        return states + self.delta(concat_state_action(states, actions), input_mask)

    def initial_hidden(self, batch_size: int) -> th.Tensor:
        """An empty tensor: the model carries no state between steps."""
        return self.parent_mask.new_zeros(0)

    def step(self, states: th.Tensor, actions: th.Tensor, hidden: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """One model step: ``(x_t, u_t, h) -> (x_t + delta, h)``."""
        return self.predict(states, actions), hidden
