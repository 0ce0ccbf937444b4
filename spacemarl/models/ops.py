"""Small helpers for the fast CPU paths of the models: a thin-input linear, token compaction."""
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


def attended_first(mask: Tensor, rows: Tensor | None = None) -> Tensor:
    """Indices [*, K'] of each row's attended keys (mask [*, K] True), in order, then masked ones as padding;
    K' is the most keys a row attends, over the rows where ``rows`` [*] is True (every row: None). A row
    outside ``rows`` that attends more than K' keys loses some: only use it for rows nobody computes.
    The indices of a row are distinct (a prefix of a permutation), so scattering back by them is exact."""
    count = mask.sum(-1)
    if rows is not None:
        count = count.masked_fill(~rows, 0)
    k = int(count.max()) if count.numel() else 0
    return torch.argsort((~mask).to(torch.uint8), dim=-1, stable=True)[..., :k]
