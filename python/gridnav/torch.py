"""PyTorch's actor and critic of a checkpoint: ``nn.Sequential(Linear, ReLU,
Linear, ReLU, Linear)`` each, with the checkpoint's weights."""

from __future__ import annotations

import os

import torch
from torch import nn

from gridnav.run import load_checkpoint


def _sequential(tensors: dict, net: str) -> nn.Sequential:
    shapes = [tensors[f"{net}.{i}.weight"].shape for i in (0, 2, 4)]
    seq = nn.Sequential(
        nn.Linear(shapes[0][1], shapes[0][0]),
        nn.ReLU(),
        nn.Linear(shapes[1][1], shapes[1][0]),
        nn.ReLU(),
        nn.Linear(shapes[2][1], shapes[2][0]),
    )
    seq.load_state_dict({k[len(net) + 1 :]: torch.from_numpy(v.copy()) for k, v in tensors.items() if k.startswith(net + ".")})
    return seq


def actor_critic(path: str | os.PathLike) -> tuple[nn.Sequential, nn.Sequential]:
    """(actor, critic) of a checkpoint file or a run directory's newest:
    the actor maps observations to action logits, the critic to values."""
    tensors = load_checkpoint(path)["tensors"]
    return _sequential(tensors, "actor"), _sequential(tensors, "critic")
