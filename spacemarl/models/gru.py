"""A GRU over whole sequences with per-step resets and holds, as one autograd node.

:func:`gru_sequence` equals the loop of :class:`torch.nn.GRUCell` steps that
:meth:`spacemarl.models.actor_critic.RecurrentMLP.forward_sequence` runs (state reset to zero at
``is_init`` steps, carried over unchanged at steps that are not ``active``), to float rounding. It
differs in how the work is laid out: one autograd node instead of ~15 per step, buffers written in
place, and in the backward the per-step arithmetic (gate derivatives, resets, holds) in one fused
numba pass, threaded over rows (a dozen tensor ops where numba cannot run). The matrix products
run per step on that step's rows, which stay in cache (measured faster on 1-2 cores than one
product over all T steps), and accumulate the weight gradients in place.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

try:
    import numba as nb

    from spacemarl.utils.jit import njit_cached
except ImportError:  # pragma: no cover - numba is a dependency; the torch ops remain
    nb = None

# Rows per step from which the backward's per-step pass runs multi-threaded; its work items.
PARALLEL_MIN_ROWS = 256
CHUNKS = 16

if nb is not None:
    @njit_cached(nogil=True)
    def _backward_rows(lo, hi, d_prev, keep_prev, g, act, rz, n, h_in, ghn, dgi, dgh, d_in):
        """Gate derivatives of one step for rows lo..hi-1: d_prev [M, H] (gradient into the next step's h_in)
        * keep_prev [M] + g [M, H] (gradient of this step's output) -> dgi, dgh [M, 3H] and d_in [M, H]
        (this step's h_in, before the recurrent product). act [M] (empty: every row active)."""
        hid = h_in.shape[1]
        has_act = act.shape[0] > 0
        one, zero = rz.dtype.type(1.0), rz.dtype.type(0.0)  # arithmetic in the arrays' precision
        for m in range(lo, hi):
            kp = keep_prev[m]
            live = one if (not has_act) or act[m] else zero
            for c in range(hid):
                dh = d_prev[m, c] * kp + g[m, c]
                d_new = dh * live  # a held step passes its gradient straight to h_in
                r, z, nn = rz[m, c], rz[m, hid + c], n[m, c]
                dn_pre = d_new * (one - z) * (one - nn * nn)
                dz_pre = d_new * (h_in[m, c] - nn) * z * (one - z)
                dr_pre = dn_pre * ghn[m, c] * r * (one - r)
                dgi[m, c] = dr_pre
                dgi[m, hid + c] = dz_pre
                dgi[m, 2 * hid + c] = dn_pre
                dgh[m, c] = dr_pre
                dgh[m, hid + c] = dz_pre
                dgh[m, 2 * hid + c] = dn_pre * r
                d_in[m, c] = (dh - d_new) + d_new * z

    @njit_cached(nogil=True)
    def _backward_step(d_prev, keep_prev, g, act, rz, n, h_in, ghn, dgi, dgh, d_in):
        _backward_rows(0, h_in.shape[0], d_prev, keep_prev, g, act, rz, n, h_in, ghn, dgi, dgh, d_in)

    @njit_cached(nogil=True, parallel=True)
    def _backward_step_parallel(d_prev, keep_prev, g, act, rz, n, h_in, ghn, dgi, dgh, d_in):
        rows = h_in.shape[0]
        chunk = (rows + CHUNKS - 1) // CHUNKS
        for c in nb.prange(CHUNKS):
            _backward_rows(c * chunk, min(rows, (c + 1) * chunk), d_prev, keep_prev, g, act, rz, n, h_in, ghn, dgi,
                           dgh, d_in)


def _lock():
    # numba's default (workqueue) pool must not run two parallel kernels at once: share the env's lock.
    from spacemarl.envs.fused import _PARALLEL_LOCK
    return _PARALLEL_LOCK


class _GRUSequence(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor, h0: Tensor, init: Tensor, active: Tensor | None, w_ih: Tensor, w_hh: Tensor,
                b_ih: Tensor, b_hh: Tensor) -> Tensor:
        m, t, _ = x.shape
        hid = h0.shape[-1]
        xt = x.detach().transpose(0, 1).contiguous()  # [T, M, in]: each step's rows contiguous
        gi = x.new_empty(m, 3 * hid)  # one step's input and recurrent projections (products per step stay in cache)
        gh = x.new_empty(m, 3 * hid)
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
            torch.addmm(b_ih, xt[s], w_ih.t(), out=gi)
            torch.addmm(b_hh, h_in, w_hh.t(), out=gh)
            rz = torch.sigmoid(torch.add(gi[:, :2 * hid], gh[:, :2 * hid], out=rz_all[s]), out=rz_all[s])
            ghn_all[s].copy_(gh[:, 2 * hid:])
            n = torch.tanh(torch.addcmul(gi[:, 2 * hid:], rz[:, :hid], ghn_all[s], out=n_all[s]), out=n_all[s])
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
        if nb is not None and xt.device.type == "cpu" and xt.dtype in (torch.float32, torch.float64):
            dx, dh, dw_ih, dw_hh, db_ih, db_hh = _GRUSequence._backward_fused(
                g.contiguous(), xt, keep, act, rz_all, n_all, h_in_all, ghn_all, w_ih, w_hh, ctx.needs_input_grad[0])
            return dx, dh, None, None, dw_ih, dw_hh, db_ih, db_hh
        dgi = xt.new_empty(t, m, 3 * hid)
        dgh = xt.new_empty(t, m, 3 * hid)
        dh = _GRUSequence._backward_ops(g, keep, act, ctx.has_active, rz_all, n_all, h_in_all, ghn_all, w_hh, dgi, dgh)
        dgi2, dgh2 = dgi.view(t * m, -1), dgh.view(t * m, -1)
        dx = (dgi2 @ w_ih).view(t, m, -1).transpose(0, 1) if ctx.needs_input_grad[0] else None
        dw_ih = dgi2.t() @ xt.view(t * m, -1)
        dw_hh = dgh2.t() @ h_in_all.view(t * m, -1)
        return dx, dh, None, None, dw_ih, dw_hh, dgi2.sum(0), dgh2.sum(0)

    @staticmethod
    def _backward_fused(g: Tensor, xt: Tensor, keep: Tensor, act: Tensor | None, rz_all: Tensor, n_all: Tensor,
                        h_in_all: Tensor, ghn_all: Tensor, w_ih: Tensor, w_hh: Tensor, need_dx: bool
                        ) -> tuple[Tensor | None, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """The backward with the per-step arithmetic in :func:`_backward_step` and every product per step
        (on one step's rows, which stay in cache); returns (dx, dh0, dW_ih, dW_hh, db_ih, db_hh)."""
        t, m, hid = h_in_all.shape
        keep_np = keep.view(t, m).numpy()
        act_np = act.view(t, m).numpy() if act is not None else np.zeros((t, 0), dtype=np.bool_)
        ones = np.ones(m, dtype=keep_np.dtype)
        threads = torch.get_num_threads()
        parallel = threads > 1 and m >= PARALLEL_MIN_ROWS
        if parallel:
            nb.set_num_threads(min(threads, nb.config.NUMBA_NUM_THREADS))
        step = _backward_step_parallel if parallel else _backward_step
        dgi, dgh = xt.new_empty(m, 3 * hid), xt.new_empty(m, 3 * hid)
        dx = xt.new_empty(t, m, xt.shape[-1]) if need_dx else None
        dw_ih, dw_hh = torch.zeros_like(w_ih), torch.zeros_like(w_hh)
        db_ih, db_hh = xt.new_zeros(3 * hid), xt.new_zeros(3 * hid)
        d_in = torch.zeros(m, hid, dtype=g.dtype)
        for s in range(t - 1, -1, -1):
            d_prev = d_in
            d_in = torch.empty_like(d_prev)
            args = (d_prev.numpy(), keep_np[s + 1] if s + 1 < t else ones, g[s].numpy(), act_np[s], rz_all[s].numpy(),
                    n_all[s].numpy(), h_in_all[s].numpy(), ghn_all[s].numpy(), dgi.numpy(), dgh.numpy(),
                    d_in.numpy())
            if parallel:
                with _lock():
                    step(*args)
            else:
                step(*args)
            d_in = torch.addmm(d_in, dgh, w_hh)
            if dx is not None:
                torch.mm(dgi, w_ih, out=dx[s])
            dw_ih.addmm_(dgi.t(), xt[s])
            dw_hh.addmm_(dgh.t(), h_in_all[s])
            db_ih += dgi.sum(0)
            db_hh += dgh.sum(0)
        return (None if dx is None else dx.transpose(0, 1)), d_in * keep[0], dw_ih, dw_hh, db_ih, db_hh

    @staticmethod
    def _backward_ops(g: Tensor, keep: Tensor, act: Tensor | None, has_active: bool, rz_all: Tensor, n_all: Tensor,
                      h_in_all: Tensor, ghn_all: Tensor, w_hh: Tensor, dgi: Tensor, dgh: Tensor) -> Tensor:
        """The recurrence of the backward as tensor ops (any device, any dtype); returns dh0."""
        t, m, hid = h_in_all.shape
        dh = g.new_zeros(m, hid)
        for s in range(t - 1, -1, -1):
            dh = dh + g[s]
            if has_active:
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
        return dh


def gru_sequence(cell: torch.nn.GRUCell, x: Tensor, h0: Tensor, is_init: Tensor, active: Tensor | None = None
                 ) -> Tensor:
    """States after each step [M, T, H] of ``cell`` over x [M, T, in] from h0 [M, H].

    is_init [M, T] bool: the state is zeroed before such a step; active [M, T] bool or None: where
    False the state is carried over (after the reset) instead of updated.
    """
    return _GRUSequence.apply(x, h0, is_init.to(torch.bool), None if active is None else active.to(torch.bool),
                              cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh)
