"""The auto-decoder network: ``f([z, xyz]) -> (object SDF, hand SDF)``, one class, two presets.

- ``paper``: the paper's description: 12 fully connected layers of 512, each followed by
  BatchNorm, ReLU and dropout 0.2, then a linear layer to 2 outputs and tanh.
- ``authors``: the variant the authors ran (DeepSDF's): nine layers of 512 with weight norm, ReLU
  and dropout 0.2 on the first eight, the input ``[z, xyz]`` concatenated again before layer 4 (the
  layer before it narrows so the width stays 512), then a linear layer to 2 outputs and tanh.

``object_net=separate`` (a named option beside both presets, off by default) gives the object SDF
its own small MLP of xyz alone (``object_layers`` x ``object_width``, ReLU, tanh) and leaves the
conditioned MLP the hand SDF only. Within one object the object's SDF is the same in every scene,
so the per-grasp code has nothing to say about it, and the paper's shared MLP spends capacity on it
that the hands need.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from ngmodel.speed import FastDropout

PRESETS = {
    "paper": {"layers": 12, "width": 512, "norm": "batch", "dropout": 0.2, "dropout_layers": 12, "skip": []},
    "authors": {"layers": 9, "width": 512, "norm": "weight", "dropout": 0.2, "dropout_layers": 8, "skip": [4]},
}


@dataclass
class DecoderConf:
    """Decoder hyper-parameters (``model.*``); ``preset`` fills the defaults of the other fields."""

    preset: str = "paper"  # paper | authors
    layers: int = 12  # hidden layers
    width: int = 512
    norm: str = "batch"  # batch | weight | none
    dropout: float = 0.2
    dropout_layers: int = 12  # dropout after the first this-many hidden layers
    skip: list[int] = field(default_factory=list)  # hidden layers that get [z, xyz] concatenated to their input
    latent_dim: int = 128
    dropout_impl: str = "torch"  # torch (nn.Dropout, the paper's) | fast (ngmodel.speed.FastDropout: CPU
    # masks ~50x cheaper there, p rounded to a multiple of 1/256; the CPU experiments use it)
    object_net: str = "shared"  # shared (the paper's: one MLP, two outputs) | separate (the object SDF
    # from its own MLP of xyz alone; the conditioned MLP predicts the hand only)
    object_layers: int = 4  # object_net=separate: hidden layers of the object MLP
    object_width: int = 128


class Decoder(nn.Module):
    """MLP from ``[z (d), xyz (3)]`` (..., d + 3) to (..., 2) in (-1, 1): object and hand SDF."""

    def __init__(self, conf: DecoderConf):
        super().__init__()
        self.conf = conf
        if conf.norm not in ("batch", "weight", "none"):
            raise ValueError(f"model.norm={conf.norm!r}: use batch, weight or none")
        d_in = conf.latent_dim + 3
        self.linears = nn.ModuleList()
        self.norms = nn.ModuleList()
        for k in range(conf.layers):
            fan_in = d_in if k == 0 else conf.width
            if k in conf.skip:
                fan_in = conf.width + d_in if k == 0 else conf.width
            out = conf.width - d_in if (k + 1) in conf.skip else conf.width
            lin = nn.Linear(fan_in, out)
            if conf.norm == "weight":
                lin = nn.utils.parametrizations.weight_norm(lin)
            self.linears.append(lin)
            self.norms.append(nn.BatchNorm1d(out) if conf.norm == "batch" else nn.Identity())
        if conf.object_net not in ("shared", "separate"):
            raise ValueError(f"model.object_net={conf.object_net!r}: use shared or separate")
        separate = conf.object_net == "separate"
        self.head = nn.Linear(conf.width, 1 if separate else 2)
        self.object_mlp = None
        if separate:
            if conf.object_layers < 1 or conf.object_width < 1:
                raise ValueError(f"model.object_layers={conf.object_layers}, model.object_width="
                                 f"{conf.object_width}: both must be >= 1 with model.object_net=separate")
            dims = [3] + [conf.object_width] * conf.object_layers
            mods = []
            for a, b in zip(dims[:-1], dims[1:], strict=True):
                mods += [nn.Linear(a, b), nn.ReLU()]
            self.object_mlp = nn.Sequential(*mods, nn.Linear(conf.object_width, 1))
        # Start the outputs near 0, inside the clamp band of the L1 loss: an output that starts
        # beyond +-delta for every point gets no gradient from the clamped loss and never learns.
        with torch.no_grad():
            for last in [self.head] + ([self.object_mlp[-1]] if separate else []):
                last.weight.mul_(0.01)
                last.bias.zero_()
        if conf.dropout_impl not in ("fast", "torch"):
            raise ValueError(f"model.dropout_impl={conf.dropout_impl!r}: use fast or torch")
        if conf.dropout <= 0:
            self.drop = nn.Identity()
        elif conf.dropout_impl == "fast":
            self.drop = FastDropout(conf.dropout)
        else:
            self.drop = nn.Dropout(conf.dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape[:-1]
        x = x.reshape(-1, x.shape[-1])
        inp = x
        for k, (lin, norm) in enumerate(zip(self.linears, self.norms, strict=True)):
            if k in self.conf.skip and k > 0:
                x = torch.cat([x, inp], dim=1)
            x = torch.relu(norm(lin(x)))
            if k < self.conf.dropout_layers:
                x = self.drop(x)
        out = self.head(x)
        if self.object_mlp is not None:  # [object SDF of xyz alone, hand SDF of (z, xyz)]
            out = torch.cat([self.object_mlp(inp[:, -3:]), out], dim=1)
        return torch.tanh(out).reshape(*shape, 2)

    def flops_per_point(self) -> int:
        """Multiply-add FLOPs (2 per MAC) of one forward pass for one point."""
        return sum(2 * m.in_features * m.out_features for m in self.modules() if isinstance(m, nn.Linear))


def decoder_conf(preset: str, latent_dim: int = 128, **overrides) -> DecoderConf:
    """A :class:`DecoderConf` from a preset name plus overrides."""
    if preset not in PRESETS:
        raise ValueError(f"model.preset={preset!r}: use one of {', '.join(PRESETS)}")
    return DecoderConf(preset=preset, latent_dim=latent_dim, **{**PRESETS[preset], **overrides})
