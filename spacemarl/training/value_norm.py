"""Running normalisation of value targets: debiased exponential moments (MAPPO's ValueNorm).

MAPPO's ``ValueNorm`` (onpolicy/utils/valuenorm.py) keeps exponential moving averages of the
batch mean and mean square of the returns, with a debiasing term, and clamps the variance at
1e-2. Its decay per update is ``beta`` (``per_element_update=False``, its default) or
``beta ** batch_size`` (``per_element_update=True``). ``per_element`` selects between the two;
``algorithm.value_norm_per_element`` (true by default, what our measured runs use) sets it.
"""
from __future__ import annotations

import torch
from torch import nn


class ValueNormalizer(nn.Module):
    """Tracks mean and variance of returns; the critic predicts normalised values."""

    def __init__(self, beta: float = 0.99999, eps: float = 1e-5, per_element: bool = True):
        super().__init__()
        self.beta, self.eps, self.per_element = beta, eps, per_element
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean_sq", torch.zeros((), dtype=torch.float64))
        self.register_buffer("debias", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """One update from the entries of ``x`` (only those where ``mask`` is true, if given)."""
        x = x.detach().double()
        if mask is not None:
            x = x[mask.expand_as(x)]
        if x.numel() == 0:
            return
        w = self.beta ** (x.numel() if self.per_element else 1)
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

    def update(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> None:  # noqa: D102
        return None

    def normalize(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return x

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return x
