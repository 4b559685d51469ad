"""The paper's network (Sec. IV-A, Fig. 3).

12 inputs -> (hidden_layers - 1) x [Linear(64) + BatchNorm + ReLU] -> Linear(K) + Softmax ->
Linear(1). The Softmax layer of width K learns the fraction of the window spent at each speed
level, the linear output weighs them: y = b0 + sum_i b_i y'_i. ``hidden_layers`` counts every
hidden layer, the width-K one included (the paper's Table I: 5 for K = 3 and 5, 6 for 10, 20).

``FoldedNet`` is the same function in numpy with BatchNorm folded into the linear layers: the
runtime's inference path (a greedy decision is a few microseconds of numpy, no torch dispatch).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class SlowdownNet(nn.Module):
    def __init__(self, n_in: int, k: int, hidden_layers: int = 5, width: int = 64) -> None:
        super().__init__()
        if hidden_layers < 1:
            raise ValueError("hidden_layers must be >= 1")
        layers: list[nn.Module] = []
        d = n_in
        for _ in range(hidden_layers - 1):
            layers += [nn.Linear(d, width), nn.BatchNorm1d(width), nn.ReLU()]
            d = width
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(d, k)
        self.out = nn.Linear(k, 1)
        self.n_in, self.k, self.hidden_layers, self.width = n_in, k, hidden_layers, width

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = torch.softmax(self.head(self.body(x)), dim=-1)
        return self.out(h).squeeze(-1)


class EnsembleNet(nn.Module):
    """Several SlowdownNets trained on the same data from different seeds; predicts their
    mean (averaging cancels part of each network's own error, which is what a scheduler that
    compares a few candidates is sensitive to)."""

    def __init__(self, members: list[SlowdownNet]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(x) for m in self.members]).mean(dim=0)


def make_net(n_in: int, k: int, hidden_layers: int, width: int, ensemble: int = 1) -> nn.Module:
    if ensemble == 1:
        return SlowdownNet(n_in, k, hidden_layers, width)
    return EnsembleNet([SlowdownNet(n_in, k, hidden_layers, width) for _ in range(ensemble)])


def fold(net: nn.Module, x_mean: np.ndarray, x_std: np.ndarray):
    """The numpy inference function of a SlowdownNet or an EnsembleNet."""
    if isinstance(net, EnsembleNet):
        return FoldedEnsemble([FoldedNet(m, x_mean, x_std) for m in net.members])
    return FoldedNet(net, x_mean, x_std)


class FoldedEnsemble:
    def __init__(self, members: list[FoldedNet]) -> None:
        self.members = members

    def __call__(self, x: np.ndarray) -> np.ndarray:
        out = self.members[0](x)
        for m in self.members[1:]:
            out = out + m(x)
        return out / len(self.members)


class FoldedNet:
    """Numpy inference of a trained SlowdownNet in eval mode (BatchNorm folded)."""

    def __init__(self, net: SlowdownNet, x_mean: np.ndarray, x_std: np.ndarray) -> None:
        net = net.eval()
        self.layers: list[tuple[np.ndarray, np.ndarray]] = []
        mods = list(net.body)
        with torch.no_grad():
            # input normalization folded into the first layer: W (x - m) / sd + b
            pre_w = 1.0 / x_std.astype(np.float64)
            pre_b = -x_mean.astype(np.float64) * pre_w
            for i in range(0, len(mods), 3):
                lin, bn = mods[i], mods[i + 1]
                w = lin.weight.double().numpy().T.copy()
                b = lin.bias.double().numpy().copy()
                g = (bn.weight / torch.sqrt(bn.running_var + bn.eps)).double().numpy()
                w = w * g
                b = (b - bn.running_mean.double().numpy()) * g + bn.bias.double().numpy()
                if pre_w is not None:
                    b = b + pre_b @ w
                    w = w * pre_w[:, None]
                    pre_w = pre_b = None
                self.layers.append((w.astype(np.float32), b.astype(np.float32)))
            hw = net.head.weight.double().numpy().T
            hb = net.head.bias.double().numpy()
            if pre_w is not None:
                hb = hb + pre_b @ hw
                hw = hw * pre_w[:, None]
            self.head = (hw.astype(np.float32), hb.astype(np.float32))
            self.out_w = net.out.weight.double().numpy().ravel().astype(np.float32)
            self.out_b = np.float32(net.out.bias.item())

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, dtype=np.float32)
        for w, b in self.layers:
            h = h @ w
            h += b
            np.maximum(h, 0.0, out=h)
        z = h @ self.head[0]
        z += self.head[1]
        z -= z.max(axis=-1, keepdims=True)
        np.exp(z, out=z)
        z /= z.sum(axis=-1, keepdims=True)
        return z @ self.out_w + self.out_b
