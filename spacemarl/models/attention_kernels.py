"""Fused CPU kernels (numba) for the graph encoder's masked attention over compact rows, forward and backward.

The dense encoder computes every node of every view; the readout reads few of them (node v of view
v and its in-neighbours). The compact path (:meth:`GraphEncoder._forward_compact`) keeps only the
nodes that are read, as rows of a ``[P, H]`` tensor, with ``slot[gv, j]`` the row of node j in view
gv (-1: not kept). :func:`masked_attention` then computes, for every query row r (node ``k[r]`` of
view ``gv[r]``, world ``g = gv[r] // V``) and head c:

    s_j = qk[r, c] . x[slot[gv, j]] + qe[r, c] * dist[g, k, j]      over the j with mask[g, k, j]
    (q[r] = (qk[r, 0], ..., qk[r, h-1], qe[r, 0], ..., qe[r, h-1]))
    a = softmax_j(s)  (all zero for a row without edges: PyG's empty softmax)
    out[r] = (sum_j a_j x_j per head [h*H], sum_j a_j per head [h], sum_j a_j dist_j per head [h])

which is what :meth:`GraphEncoder._attend` builds from ~10 tensor ops over the dense
[G, V, R, h, E] score tensor. The kernels visit only the edges and keep every intermediate in
registers; ``alpha`` (kept for the backward) holds a row's weights in the order of its sources
(entries past a row's edge count are unset). Rows must be sorted by view (the multi-threaded backward splits work at view
boundaries, so no two threads add into the same source row).
"""
from __future__ import annotations

import math

import numpy as np
import torch

try:
    import numba as nb

    from spacemarl.utils.jit import njit_cached
except ImportError:  # pragma: no cover - numba is a dependency; this keeps the torch path importable
    nb = None

# Work items of the multi-threaded kernels (blocks of query rows, split at view boundaries).
CHUNKS = 32
# Query rows from which the multi-threaded kernels are used.
PARALLEL_MIN_ROWS = 4096


def available() -> bool:
    """True when the fused kernels can run (numba importable)."""
    return nb is not None


if nb is not None:
    # Summation order may change (reassoc: vectorised dot products) and a*b+c may fuse (contract); no
    # assumption about infinities or NaN is made, so the masked softmax keeps its semantics.
    _FAST = {"reassoc", "contract", "nsz"}
    _jit = njit_cached(nogil=True, fastmath=_FAST)

    @_jit
    def _forward_rows(lo, hi, q, heads, x, slot, row_gv, row_k, mask, dist, views, out, alpha):
        hid = x.shape[1]
        qe0 = heads * hid  # q[r] = (query-key part per head [h*H], edge part per head [h])
        n_src = mask.shape[2]
        base_sum, base_d = heads * hid, heads * hid + heads
        src = np.empty(n_src, dtype=np.int64)  # the row's sources j and their rows in x
        rows = np.empty(n_src, dtype=np.int64)
        for r in range(lo, hi):
            gv = row_gv[r]
            g, k = gv // views, row_k[r]
            for c in range(out.shape[1]):
                out[r, c] = 0.0
            cnt = 0
            for j in range(n_src):
                if mask[g, k, j]:
                    src[cnt] = j
                    rows[cnt] = slot[gv, j]
                    cnt += 1
            if cnt == 0:
                continue
            for c in range(heads):
                m = -np.inf
                for i in range(cnt):
                    j, p = src[i], rows[i]
                    s = q[r, qe0 + c] * dist[g, k, j]
                    for f in range(hid):
                        s += q[r, c * hid + f] * x[p, f]
                    alpha[r, c, i] = s
                    m = max(m, s)
                tot = 0.0
                for i in range(cnt):
                    e = math.exp(alpha[r, c, i] - m)
                    alpha[r, c, i] = e
                    tot += e
                inv = 1.0 / tot
                ad = 0.0
                for i in range(cnt):
                    j, p = src[i], rows[i]
                    a = alpha[r, c, i] * inv
                    alpha[r, c, i] = a
                    ad += a * dist[g, k, j]
                    for f in range(hid):
                        out[r, c * hid + f] += a * x[p, f]
                out[r, base_sum + c] = 1.0
                out[r, base_d + c] = ad

    @_jit
    def _backward_rows(lo, hi, gout, q, heads, x, slot, row_gv, row_k, mask, dist, views, alpha, gq, gx):
        hid = x.shape[1]
        qe0 = heads * hid
        n_src = mask.shape[2]
        base_d = heads * hid + heads
        da = np.empty(n_src, dtype=np.float64)
        src = np.empty(n_src, dtype=np.int64)
        rows = np.empty(n_src, dtype=np.int64)
        for r in range(lo, hi):
            gv = row_gv[r]
            g, k = gv // views, row_k[r]
            for c in range(gq.shape[1]):
                gq[r, c] = 0.0
            cnt = 0
            for j in range(n_src):
                if mask[g, k, j]:
                    src[cnt] = j
                    rows[cnt] = slot[gv, j]
                    cnt += 1
            for c in range(heads):
                g_ad = gout[r, base_d + c]
                dot = 0.0
                for i in range(cnt):
                    j, p = src[i], rows[i]
                    v = g_ad * dist[g, k, j]
                    for f in range(hid):
                        v += gout[r, c * hid + f] * x[p, f]
                    da[i] = v
                    dot += alpha[r, c, i] * v
                g_qe = 0.0
                for i in range(cnt):
                    j, p = src[i], rows[i]
                    a = alpha[r, c, i]
                    ds = a * (da[i] - dot)
                    g_qe += ds * dist[g, k, j]
                    for f in range(hid):
                        gq[r, c * hid + f] += ds * x[p, f]
                        gx[p, f] += a * gout[r, c * hid + f] + ds * q[r, c * hid + f]
                gq[r, qe0 + c] = g_qe

    @_jit
    def forward_serial(q, heads, x, slot, row_gv, row_k, mask, dist, views, out, alpha):
        _forward_rows(0, q.shape[0], q, heads, x, slot, row_gv, row_k, mask, dist, views, out, alpha)

    @njit_cached(nogil=True, parallel=True, fastmath=_FAST)
    def forward_parallel(q, heads, x, slot, row_gv, row_k, mask, dist, views, out, alpha, bounds):
        for c in nb.prange(bounds.shape[0] - 1):
            _forward_rows(bounds[c], bounds[c + 1], q, heads, x, slot, row_gv, row_k, mask, dist, views, out, alpha)

    @_jit
    def backward_serial(gout, q, heads, x, slot, row_gv, row_k, mask, dist, views, alpha, gq, gx):
        _backward_rows(0, q.shape[0], gout, q, heads, x, slot, row_gv, row_k, mask, dist, views, alpha, gq, gx)

    @njit_cached(nogil=True, parallel=True, fastmath=_FAST)
    def backward_parallel(gout, q, heads, x, slot, row_gv, row_k, mask, dist, views, alpha, gq, gx, bounds):
        for c in nb.prange(bounds.shape[0] - 1):
            _backward_rows(bounds[c], bounds[c + 1], gout, q, heads, x, slot, row_gv, row_k, mask, dist, views, alpha,
                           gq, gx)


def _bounds(row_gv: torch.Tensor) -> np.ndarray | None:
    """Row blocks for the multi-threaded kernels, split where the view changes; None: run serially."""
    rows = row_gv.shape[0]
    threads = torch.get_num_threads()
    if threads < 2 or rows < PARALLEL_MIN_ROWS:
        return None
    nb.set_num_threads(min(threads, nb.config.NUMBA_NUM_THREADS))
    views = torch.linspace(0, int(row_gv[-1]) + 1, CHUNKS + 1).long()
    return torch.searchsorted(row_gv, views).numpy()


def _lock():
    # numba's default (workqueue) pool must not run two parallel kernels at once: share the env's lock.
    from spacemarl.envs.fused import _PARALLEL_LOCK
    return _PARALLEL_LOCK


class _MaskedAttention(torch.autograd.Function):
    @staticmethod
    def forward(ctx, q: torch.Tensor, heads: int, x: torch.Tensor, slot: torch.Tensor, row_gv: torch.Tensor,
                row_k: torch.Tensor, mask: torch.Tensor, dist: torch.Tensor, views: int) -> torch.Tensor:
        r, hid = q.shape[0], x.shape[1]
        q, x = q.detach().contiguous(), x.detach().contiguous()
        out = q.new_empty(r, heads * hid + 2 * heads)
        alpha = q.new_empty(r, heads, mask.shape[-1])
        bounds = _bounds(row_gv)
        args = (q.numpy(), heads, x.numpy(), slot.numpy(), row_gv.numpy(), row_k.numpy(), mask.numpy(), dist.numpy(),
                views, out.numpy(), alpha.numpy())
        if bounds is None:
            forward_serial(*args)
        else:
            with _lock():
                forward_parallel(*args, bounds)
        ctx.save_for_backward(q, x, slot, row_gv, row_k, mask, dist, alpha)
        ctx.heads, ctx.views, ctx.bounds = heads, views, bounds
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, gout: torch.Tensor):
        q, x, slot, row_gv, row_k, mask, dist, alpha = ctx.saved_tensors
        gout = gout.contiguous()
        gq, gx = torch.empty_like(q), torch.zeros_like(x)
        args = (gout.numpy(), q.numpy(), ctx.heads, x.numpy(), slot.numpy(), row_gv.numpy(), row_k.numpy(),
                mask.numpy(), dist.numpy(), ctx.views, alpha.numpy(), gq.numpy(), gx.numpy())
        if ctx.bounds is None:
            backward_serial(*args)
        else:
            with _lock():
                backward_parallel(*args, ctx.bounds)
        return gq, None, gx, None, None, None, None, None, None


def supports(*tensors: torch.Tensor) -> bool:
    """Whether the fused kernels can take these tensors (CPU, float32/float64, numba available)."""
    if nb is None:
        return False
    dtypes = {t.dtype for t in tensors if t.is_floating_point()}
    return all(t.device.type == "cpu" for t in tensors) and len(dtypes) == 1 and \
        dtypes <= {torch.float32, torch.float64}


def masked_attention(q: torch.Tensor, heads: int, x: torch.Tensor, slot: torch.Tensor, row_gv: torch.Tensor,
                     row_k: torch.Tensor, mask: torch.Tensor, dist: torch.Tensor, views: int) -> torch.Tensor:
    """Fused masked attention over compact rows (module docstring); differentiable in ``q`` and ``x``.

    q [R, h*H + h]: per query row the query-key vectors of the h heads, then their edge coefficients
    (rows sorted by view ``row_gv`` [R] int64, destination node ``row_k`` [R] int64); x [P, H] the
    kept source nodes, slot [G*V, E] int64 their rows; mask [G, N, E] bool and dist [G, N, E] the
    world graph (edge j -> k). Returns [R, h*H + 2h].
    """
    return _MaskedAttention.apply(q, heads, x, slot.contiguous(), row_gv.contiguous(), row_k.contiguous(),
                                  mask.to(torch.bool).contiguous(), dist.to(q.dtype).contiguous(), views)
