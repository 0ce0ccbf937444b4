"""A GRU over whole sequences with per-step resets and holds, as one autograd node.

:func:`gru_sequence` equals the loop of :class:`torch.nn.GRUCell` steps that
:meth:`spacemarl.models.actor_critic.RecurrentMLP.forward_sequence` runs (state reset to zero at
``is_init`` steps, carried over unchanged at steps that are not ``active``), to float rounding. It
differs in how the work is laid out: the input projection of all T steps is one matrix product,
each step does one recurrent product (the cell loop under autograd does two forward and four
backward products per step), and the weight gradients are one product each over all steps.
"""
from __future__ import annotations

import torch
from torch import Tensor


class _GRUSequence(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor, h0: Tensor, init: Tensor, active: Tensor | None, w_ih: Tensor, w_hh: Tensor,
                b_ih: Tensor, b_hh: Tensor) -> Tensor:
        m, t, _ = x.shape
        hid = h0.shape[-1]
        xt = x.detach().transpose(0, 1).contiguous()  # [T, M, in]: each step's rows contiguous
        gi = torch.addmm(b_ih, xt.view(t * m, -1), w_ih.t()).view(t, m, 3 * hid)
        keep = (~init).t().unsqueeze(-1).to(x.dtype)  # [T, M, 1]: 0 where the state resets
        act = None if active is None else active.t().unsqueeze(-1)  # [T, M, 1] bool
        h_in_all = x.new_empty(t, m, hid)
        rz_all = x.new_empty(t, m, 2 * hid)
        n_all = x.new_empty(t, m, hid)
        ghn_all = x.new_empty(t, m, hid)
        out = x.new_empty(t, m, hid)
        h = h0.detach()
        for s in range(t):
            h_in = torch.mul(h, keep[s], out=h_in_all[s])
            gh = torch.addmm(b_hh, h_in, w_hh.t())
            rz = torch.sigmoid(torch.add(gi[s, :, :2 * hid], gh[:, :2 * hid], out=rz_all[s]), out=rz_all[s])
            ghn_all[s].copy_(gh[:, 2 * hid:])
            n = torch.tanh(torch.addcmul(gi[s, :, 2 * hid:], rz[:, :hid], ghn_all[s], out=n_all[s]), out=n_all[s])
            h_new = torch.addcmul(n, rz[:, hid:], h_in - n, out=out[s])  # n + z (h_in - n)
            if act is not None:
                torch.where(act[s], h_new, h_in, out=out[s])
            h = out[s]
        ctx.save_for_backward(xt, h_in_all, rz_all, n_all, ghn_all, keep, act, w_ih, w_hh)
        ctx.has_active = act is not None
        return out.transpose(0, 1)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, gout: Tensor):
        xt, h_in_all, rz_all, n_all, ghn_all, keep, act, w_ih, w_hh = ctx.saved_tensors
        t, m, hid = h_in_all.shape
        g = gout.transpose(0, 1)  # [T, M, H]
        dgi = xt.new_empty(t, m, 3 * hid)
        dgh = xt.new_empty(t, m, 3 * hid)
        dh = xt.new_zeros(m, hid)
        for s in range(t - 1, -1, -1):
            dh = dh + g[s]
            if ctx.has_active:
                d_new = dh * act[s]
                d_in = dh - d_new
            else:
                d_new, d_in = dh, None
            r, z = rz_all[s, :, :hid], rz_all[s, :, hid:]
            n, h_in = n_all[s], h_in_all[s]
            d_in = d_new * z if d_in is None else d_in + d_new * z
            dn_pre = d_new * (1 - z) * (1 - n * n)
            dz_pre = d_new * (h_in - n) * z * (1 - z)
            dr_pre = dn_pre * ghn_all[s] * r * (1 - r)
            dgi[s, :, :hid] = dr_pre
            dgi[s, :, hid:2 * hid] = dz_pre
            dgi[s, :, 2 * hid:] = dn_pre
            dgh[s, :, :2 * hid] = dgi[s, :, :2 * hid]
            torch.mul(dn_pre, r, out=dgh[s, :, 2 * hid:])
            d_in = torch.addmm(d_in, dgh[s], w_hh)
            dh = d_in * keep[s]
        dgi2, dgh2 = dgi.view(t * m, -1), dgh.view(t * m, -1)
        dx = (dgi2 @ w_ih).view(t, m, -1).transpose(0, 1) if ctx.needs_input_grad[0] else None
        dw_ih = (xt.view(t * m, -1).t() @ dgi2).t()
        dw_hh = (h_in_all.view(t * m, -1).t() @ dgh2).t()
        return dx, dh, None, None, dw_ih, dw_hh, dgi2.sum(0), dgh2.sum(0)


def gru_sequence(cell: torch.nn.GRUCell, x: Tensor, h0: Tensor, is_init: Tensor, active: Tensor | None = None
                 ) -> Tensor:
    """States after each step [M, T, H] of ``cell`` over x [M, T, in] from h0 [M, H].

    is_init [M, T] bool: the state is zeroed before such a step; active [M, T] bool or None: where
    False the state is carried over (after the reset) instead of updated.
    """
    return _GRUSequence.apply(x, h0, is_init.to(torch.bool), None if active is None else active.to(torch.bool),
                              cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh)
