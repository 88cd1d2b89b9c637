"""Small building blocks shared by every world-model network."""

from collections.abc import Sequence

import torch as th
from torch import nn


def build_mlp(
    input_dim: int, hidden_sizes: Sequence[int], output_dim: int, activation: type[nn.Module] = nn.ReLU
) -> nn.Sequential:
    """
    A plain MLP ``input -> hidden... -> output`` (no activation on the output).

    :param input_dim: Size of the input vector.
    :param hidden_sizes: Width of each hidden layer; empty gives a single linear layer.
    :param output_dim: Size of the output vector.
    :param activation: Activation class placed after every hidden layer.
    """
    layers: list[nn.Module] = []
    last = input_dim
    for width in hidden_sizes:
        layers += [nn.Linear(last, width), activation()]
        last = width
    layers.append(nn.Linear(last, output_dim))
    return nn.Sequential(*layers)


def orthogonal_init_(module: nn.Module) -> None:
    """Orthogonal weights and zero biases for every linear and recurrent layer, as the SAC-SVG reference."""
    for sub in module.modules():
        if isinstance(sub, nn.Linear):
            nn.init.orthogonal_(sub.weight)
            nn.init.zeros_(sub.bias)
        elif isinstance(sub, nn.GRU):
            for name, param in sub.named_parameters():
                if "weight" in name:
                    nn.init.orthogonal_(param)
                else:
                    nn.init.zeros_(param)


def concat_state_action(states: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """``[x, u]`` along the last dimension."""
    return th.cat([states, actions], dim=-1)
