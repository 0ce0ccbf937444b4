"""Small autograd helpers for the fast CPU paths of the models."""
from __future__ import annotations

import torch
from torch import Tensor


class _ThinLinear(torch.autograd.Function):
    """``F.linear`` whose weight gradient is computed as ``(x^T g)^T``.

    For inputs with few features (e.g. [M, 10] with M ~ 1e5) MKL computes ``g^T x`` several times
    slower than the same product laid out as ``x^T g`` (measured on 1-2 cores); the numbers are the same
    up to summation order.
    """

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        return torch.nn.functional.linear(x, weight, bias)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g: Tensor):
        x, weight = ctx.saved_tensors
        x2, g2 = x.reshape(-1, x.shape[-1]), g.reshape(-1, g.shape[-1])
        gx = (g2 @ weight).view(x.shape) if ctx.needs_input_grad[0] else None
        gw = (x2.t() @ g2).t() if ctx.needs_input_grad[1] else None
        gb = g2.sum(0) if ctx.has_bias and ctx.needs_input_grad[2] else None
        return gx, gw, gb


def thin_linear(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """``torch.nn.functional.linear(x, weight, bias)`` with a faster weight gradient for thin ``x``."""
    return _ThinLinear.apply(x, weight, bias)
