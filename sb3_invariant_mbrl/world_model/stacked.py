"""
Several networks of one architecture run as one batched pass: their parameters are stacked along a new leading
axis and every linear layer becomes one batched matmul (``baddbmm``), so ``K`` models cost the operator count of
one. The invariant trainer steps its two dynamics models (and gives its critic one gradient per model step) this
way; the stacked tensors are built from the modules' own parameters, so modules, optimizers and saved files do
not change.
"""

from collections.abc import Sequence

import torch as th
from torch import nn

from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics
from sb3_invariant_mbrl.world_model.mlp import concat_state_action

#: One stacked linear layer: weight ``(K, out, in)`` and bias ``(K, out)``.
StackedLinear = tuple[th.Tensor, th.Tensor]


def stacked_linear(x: th.Tensor, layer: StackedLinear) -> th.Tensor:
    """``x[k] @ W[k]^T + b[k]`` for every ``k``; ``x`` is ``(K, ..., in)``."""
    weight, bias = layer
    flat = x.reshape(x.shape[0], -1, x.shape[-1])
    out = th.baddbmm(bias.unsqueeze(1), flat, weight.transpose(1, 2))
    return out.reshape(*x.shape[:-1], weight.shape[1])


def flat_layers(network: nn.Module) -> list[nn.Module]:
    """The layers of a (possibly nested) ``nn.Sequential``, in order."""
    if isinstance(network, nn.Sequential):
        return [layer for module in network for layer in flat_layers(module)]
    return [network]


class StackedMLP:
    """
    ``K`` copies of an MLP made of ``nn.Linear`` and parameter-free layers (an ``nn.Sequential``, as
    ``build_mlp`` makes), applied to ``(K, ..., in)`` inputs, copy ``k`` to slice ``k``.

    :param layers: Per module of the MLP, its :data:`StackedLinear` or None for a parameter-free module.
    :param modules: The modules of one copy (the parameter-free ones are applied as they are).
    """

    def __init__(self, layers: Sequence[StackedLinear | None], modules: Sequence[nn.Module]) -> None:
        self.layers = list(layers)
        self.modules = list(modules)

    @classmethod
    def stack(cls, networks: Sequence[nn.Sequential]) -> "StackedMLP":
        """The stack of ``networks`` (one architecture); gradients flow back to their own parameters."""
        layers: list[StackedLinear | None] = []
        for parts in zip(*(flat_layers(network) for network in networks)):
            if isinstance(parts[0], nn.Linear):
                layers.append((th.stack([p.weight for p in parts]), th.stack([p.bias for p in parts])))
            elif any(True for _ in parts[0].parameters()):
                raise TypeError(f"StackedMLP supports nn.Linear and parameter-free layers, got {type(parts[0]).__name__}.")
            else:
                layers.append(None)
        return cls(layers, flat_layers(networks[0]))

    @classmethod
    def split_copies(cls, network: nn.Sequential, copies: int) -> "StackedMLP":
        """
        ``copies`` copies of one ``network`` as fresh leaf tensors (detached, requiring gradients), so that each
        copy gets its own gradient (read them with :meth:`gradients`), e.g. one per model step of a shared critic.
        """
        layers: list[StackedLinear | None] = []
        for module in flat_layers(network):
            if isinstance(module, nn.Linear):
                weight, bias = (
                    p.detach().unsqueeze(0).repeat(copies, *([1] * p.dim())).requires_grad_(p.requires_grad)
                    for p in (module.weight, module.bias)
                )
                layers.append((weight, bias))
            else:
                layers.append(None)
        return cls(layers, flat_layers(network))

    def parameters(self) -> list[th.Tensor]:
        return [tensor for layer in self.layers if layer is not None for tensor in layer]

    def gradients(self, copy: int) -> list[th.Tensor | None]:
        """Copy ``copy``'s gradient of every parameter, in the order of the network's ``parameters()``."""
        return [None if tensor.grad is None else tensor.grad[copy] for tensor in self.parameters()]

    def __call__(self, x: th.Tensor) -> th.Tensor:
        for layer, module in zip(self.layers, self.modules):
            x = module(x) if layer is None else stacked_linear(x, layer)
        return x


class StackedDynamics:
    """
    ``K`` :class:`RecurrentDynamics` of one architecture, rolled together: model ``k`` on inputs ``[k]``.
    Built from the models' own parameters (``th.stack``), so gradients reach each model's parameters.

    :param models: The models, in stacking order.
    """

    def __init__(self, models: Sequence[RecurrentDynamics]) -> None:
        first = models[0]
        self.encoder = StackedMLP.stack([model.encoder for model in models])
        self.decoder = StackedMLP.stack([model.decoder for model in models])
        self.gru_layers = first.gru_layers
        self.gru_hidden = first.gru_hidden
        self.gru = [
            tuple(
                th.stack([getattr(model.gru, f"{name}_l{layer}") for model in models])
                for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
            )
            for layer in range(first.gru_layers)
        ]

    def _gru_cell(self, x: th.Tensor, hidden: th.Tensor, layer: int) -> th.Tensor:
        """PyTorch's GRU cell (``nn.GRU``'s equations, in its order of operations), batched over models."""
        weight_ih, weight_hh, bias_ih, bias_hh = self.gru[layer]
        input_gates = stacked_linear(x, (weight_ih, bias_ih)).chunk(3, dim=-1)
        hidden_gates = stacked_linear(hidden, (weight_hh, bias_hh)).chunk(3, dim=-1)
        reset = (input_gates[0] + hidden_gates[0]).sigmoid_()  # in place where autograd allows, as nn.GRU's cell
        update = (input_gates[1] + hidden_gates[1]).sigmoid_()
        new = (input_gates[2] + reset * hidden_gates[2]).tanh_()
        return (hidden - new).mul_(update).add_(new)

    def rollout(self, x0: th.Tensor, actions: th.Tensor, detach_feedback: bool = False) -> th.Tensor:
        """
        Open-loop rollouts of every model on its own windows, as :meth:`RecurrentDynamics.rollout` with given actions.

        :param x0: ``(K, batch, obs_dim)``, normalized.
        :param actions: ``(K, horizon, batch, action_dim)``.
        :return: The predicted states ``x_1..x_T``, ``(K, horizon, batch, obs_dim)``.
        """
        hidden = [x0.new_zeros(x0.shape[0], x0.shape[1], self.gru_hidden) for _ in range(self.gru_layers)]
        current, states = x0, []
        for t in range(actions.shape[1]):
            feed = current.detach() if detach_feedback else current
            output = self.encoder(concat_state_action(feed, actions[:, t]))
            for layer in range(self.gru_layers):
                hidden[layer] = self._gru_cell(output, hidden[layer], layer)
                output = hidden[layer]
            current = feed + self.decoder(output)
            states.append(current)
        return th.stack(states, dim=1)
