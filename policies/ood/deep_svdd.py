"""Deep SVDD (Ruff et al., 2018), one-class objective, for the states of D.

As in the paper: the loss is mean ||phi(x) - c||^2 plus weight decay; every layer is bias-free
and the output is unbounded (either would let phi collapse to the constant c); c is fixed to the
mean of an initial forward pass, with near-zero components nudged away from 0. Inference runs
in numpy, so scoring one state costs microseconds in the control loop.

A component that D never varies (the tilt of a can that was always upright) is invisible to the network:
its input weights get no gradient, and Adam's weight decay drives them to zero. Such components are
recorded at fit time and checked directly: any departure from D's value adds ``(departure / FIXED_SCALE)^2``
to the score, so it is OOD however small the network says it is.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from policies.ood.base import DEFAULT_QUANTILE, calibrate

FIXED_STD = 1e-9
"""A component whose standard deviation over D is below this is one D never varies."""
FIXED_SCALE = 1e-3
"""A departure of this much from a fixed component's value adds 1 to the score (thresholds are ~1e-2)."""


@dataclass(frozen=True)
class SVDDConfig:
    hidden: tuple[int, ...] = (128,)
    """The authors' network: state -> 128 -> ReLU -> rep_dim, without biases."""
    rep_dim: int = 2
    epochs: int = 200
    batch_size: int = 512
    lr: float = 3e-3
    weight_decay: float = 1e-6
    eps: float = 0.1
    seed: int = 0


@dataclass
class DeepSVDD:
    weights: list[np.ndarray]
    mean: np.ndarray
    std: np.ndarray
    center: np.ndarray
    threshold: float = np.inf
    quantile: float = DEFAULT_QUANTILE
    fixed: np.ndarray | None = None
    """Per component: did D never vary it (checked directly, see the module's docstring)? None: none was."""

    @property
    def state_dim(self) -> int:
        return int(self.mean.shape[0])

    def embed(self, states: np.ndarray) -> np.ndarray:
        h = (np.asarray(states, dtype=np.float64) - self.mean) / self.std
        last = len(self.weights) - 1
        for i, w in enumerate(self.weights):
            h = h @ w
            if i < last:
                np.maximum(h, 0.0, out=h)
        return h

    def score(self, states: np.ndarray) -> np.ndarray:
        diff = self.embed(states) - self.center
        score = (diff * diff).sum(axis=-1)
        if self.fixed is not None:  # None unless D left some component fixed (see fit_deep_svdd)
            away = (np.asarray(states, dtype=np.float64)[..., self.fixed] - self.mean[self.fixed]) / FIXED_SCALE
            score = score + (away * away).sum(axis=-1)
        return score

    def fit_threshold(self, heldout_states: np.ndarray, quantile: float = DEFAULT_QUANTILE) -> DeepSVDD:
        self.quantile = quantile
        self.threshold = calibrate(self.score(heldout_states), quantile)
        return self

    def save(self, path: Path) -> None:
        arrays = {f"w{i}": w for i, w in enumerate(self.weights)}
        np.savez_compressed(
            path,
            mean=self.mean,
            std=self.std,
            center=self.center,
            threshold=np.float64(self.threshold),
            quantile=np.float64(self.quantile),
            **({} if self.fixed is None else {"fixed": self.fixed}),
            **arrays,
        )

    @classmethod
    def load(cls, path: Path) -> DeepSVDD:
        with np.load(path) as z:
            n = sum(1 for k in z.files if k.startswith("w"))
            return cls(
                weights=[z[f"w{i}"] for i in range(n)],
                mean=z["mean"],
                std=z["std"],
                center=z["center"],
                threshold=float(z["threshold"]),
                quantile=float(z["quantile"]),
                fixed=z["fixed"] if "fixed" in z.files else None,
            )


def fit_deep_svdd(states: np.ndarray, config: SVDDConfig = SVDDConfig()) -> DeepSVDD:
    """Train on in-distribution states; the threshold is set separately on held-out states."""
    import torch
    from torch import nn

    torch.manual_seed(config.seed)
    x = np.asarray(states, dtype=np.float64)
    spread = x.std(axis=0)
    mean, std = x.mean(axis=0), spread + 1e-8
    data = torch.as_tensor((x - mean) / std, dtype=torch.float32)
    dims = [x.shape[1], *config.hidden, config.rep_dim]
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1], bias=False))
        if i < len(dims) - 2:
            layers.append(nn.ReLU())
    net = nn.Sequential(*layers)
    with torch.no_grad():
        c = net(data).mean(dim=0)
        small = c.abs() < config.eps
        c[small & (c < 0)] = -config.eps
        c[small & (c >= 0)] = config.eps
    opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    gen = torch.Generator().manual_seed(config.seed)
    for _ in range(config.epochs):
        for idx in torch.randperm(len(data), generator=gen).split(config.batch_size):
            loss = ((net(data[idx]) - c) ** 2).sum(dim=1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    weights = [m.weight.detach().numpy().T.astype(np.float64).copy() for m in net if isinstance(m, nn.Linear)]
    fixed = spread < FIXED_STD
    center = c.numpy().astype(np.float64)
    return DeepSVDD(weights=weights, mean=mean, std=std, center=center, fixed=fixed if fixed.any() else None)
