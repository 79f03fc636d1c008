"""The SAC actor as plain numpy: the deterministic action tanh(mu(MLP(s))).

``model.predict`` costs 0.25-0.5 ms per call through torch; the same arithmetic in numpy is a
few microseconds for one state and batches for free, which the 20 Hz loop and the benchmarks need.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NumpyActor:
    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]

    @classmethod
    def from_sb3(cls, model: object) -> NumpyActor:
        """Copy the layers of a stable-baselines3 SAC actor (ReLU hidden layers, linear mu)."""
        import torch

        actor = model.policy.actor  # type: ignore[attr-defined]
        linears = [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)] + [actor.mu]
        with torch.no_grad():
            ws = tuple(m.weight.detach().cpu().numpy().T.astype(np.float64).copy() for m in linears)
            bs = tuple(m.bias.detach().cpu().numpy().astype(np.float64).copy() for m in linears)
        return cls(ws, bs)

    @property
    def state_dim(self) -> int:
        return int(self.weights[0].shape[0])

    def __call__(self, states: np.ndarray) -> np.ndarray:
        """Actions in [-1, 1] for states of shape (d,) or (n, d)."""
        h = np.asarray(states, dtype=np.float64)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < last:
                np.maximum(h, 0.0, out=h)
        return np.tanh(h)
