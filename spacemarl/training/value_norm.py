"""Running normalisation of value targets (MAPPO's ValueNorm: debiased exponential moments)."""
from __future__ import annotations

import torch
from torch import nn


class ValueNormalizer(nn.Module):
    """Tracks mean and variance of returns; the critic predicts normalised values."""

    def __init__(self, beta: float = 0.99999, eps: float = 1e-5):
        super().__init__()
        self.beta, self.eps = beta, eps
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean_sq", torch.zeros((), dtype=torch.float64))
        self.register_buffer("debias", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.detach().double()
        w = self.beta ** x.numel() if self.beta < 1 else 0.0
        self.mean.mul_(w).add_(x.mean() * (1 - w))
        self.mean_sq.mul_(w).add_((x * x).mean() * (1 - w))
        self.debias.mul_(w).add_(1 - w)

    def _moments(self) -> tuple[torch.Tensor, torch.Tensor]:
        d = self.debias.clamp_min(self.eps)
        mean = self.mean / d
        var = (self.mean_sq / d - mean * mean).clamp_min(1e-2)
        return mean, var

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self._moments()
        return ((x - mean) / var.sqrt()).to(x.dtype)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self._moments()
        return (x * var.sqrt() + mean).to(x.dtype)


class IdentityNormalizer(ValueNormalizer):
    """No normalisation (``algorithm.value_normalization=false``)."""

    def update(self, x: torch.Tensor) -> None:  # noqa: D102
        return None

    def normalize(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return x

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return x
