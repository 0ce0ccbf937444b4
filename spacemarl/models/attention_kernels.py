"""Fused CPU kernels (numba) for the graph encoder's masked attention over compact rows, forward and backward.

The dense encoder computes every node of every view; the readout reads few of them (node v of view
v and its in-neighbours). The compact path (:meth:`GraphEncoder._forward_compact`) keeps only the
nodes that are read, as rows of a ``[P, H]`` tensor, with ``slot[gv, j]`` the row of node j in view
gv (-1: not kept). :func:`masked_attention` then computes, for every query row r (node ``k[r]`` of
view ``gv[r]``, world ``g = gv[r] // V``) and head c:

    s_j = qk[r, c] . x[slot[gv, j]] + qe[r, c] * dist[g, k, j]      over the j with mask[g, k, j]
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
    def _forward_rows(lo, hi, qk, qe, x, slot, row_gv, row_k, mask, dist, views, out, alpha):
        heads, hid = qk.shape[1], qk.shape[2]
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
                    s = qe[r, c] * dist[g, k, j]
                    for f in range(hid):
                        s += qk[r, c, f] * x[p, f]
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
    def _backward_rows(lo, hi, gout, qk, x, slot, row_gv, row_k, mask, dist, views, alpha, gqk, gqe, gx):
        heads, hid = qk.shape[1], qk.shape[2]
        n_src = mask.shape[2]
        base_d = heads * hid + heads
        da = np.empty(n_src, dtype=np.float64)
        src = np.empty(n_src, dtype=np.int64)
        rows = np.empty(n_src, dtype=np.int64)
        for r in range(lo, hi):
            gv = row_gv[r]
            g, k = gv // views, row_k[r]
            for c in range(heads):
                gqe[r, c] = 0.0
                for f in range(hid):
                    gqk[r, c, f] = 0.0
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
                        gqk[r, c, f] += ds * x[p, f]
                        gx[p, f] += a * gout[r, c * hid + f] + ds * qk[r, c, f]
                gqe[r, c] = g_qe

    @_jit
    def forward_serial(qk, qe, x, slot, row_gv, row_k, mask, dist, views, out, alpha):
        _forward_rows(0, qk.shape[0], qk, qe, x, slot, row_gv, row_k, mask, dist, views, out, alpha)

    @njit_cached(nogil=True, parallel=True, fastmath=_FAST)
    def forward_parallel(qk, qe, x, slot, row_gv, row_k, mask, dist, views, out, alpha, bounds):
        for c in nb.prange(bounds.shape[0] - 1):
            _forward_rows(bounds[c], bounds[c + 1], qk, qe, x, slot, row_gv, row_k, mask, dist, views, out, alpha)

    @_jit
    def backward_serial(gout, qk, x, slot, row_gv, row_k, mask, dist, views, alpha, gqk, gqe, gx):
        _backward_rows(0, qk.shape[0], gout, qk, x, slot, row_gv, row_k, mask, dist, views, alpha, gqk, gqe, gx)

    @njit_cached(nogil=True, parallel=True, fastmath=_FAST)
    def backward_parallel(gout, qk, x, slot, row_gv, row_k, mask, dist, views, alpha, gqk, gqe, gx, bounds):
        for c in nb.prange(bounds.shape[0] - 1):
            _backward_rows(bounds[c], bounds[c + 1], gout, qk, x, slot, row_gv, row_k, mask, dist, views, alpha,
                           gqk, gqe, gx)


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
    def forward(ctx, qk: torch.Tensor, qe: torch.Tensor, x: torch.Tensor, slot: torch.Tensor, row_gv: torch.Tensor,
                row_k: torch.Tensor, mask: torch.Tensor, dist: torch.Tensor, views: int) -> torch.Tensor:
        r, h, hid = qk.shape
        qk, qe, x = (t.detach().contiguous() for t in (qk, qe, x))
        out = qk.new_empty(r, h * hid + 2 * h)
        alpha = qk.new_empty(r, h, mask.shape[-1])
        bounds = _bounds(row_gv)
        args = (qk.numpy(), qe.numpy(), x.numpy(), slot.numpy(), row_gv.numpy(), row_k.numpy(), mask.numpy(),
                dist.numpy(), views, out.numpy(), alpha.numpy())
        if bounds is None:
            forward_serial(*args)
        else:
            with _lock():
                forward_parallel(*args, bounds)
        ctx.save_for_backward(qk, x, slot, row_gv, row_k, mask, dist, alpha)
        ctx.views = views
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, gout: torch.Tensor):
        qk, x, slot, row_gv, row_k, mask, dist, alpha = ctx.saved_tensors
        gout = gout.contiguous()
        gqk, gqe, gx = torch.empty_like(qk), qk.new_empty(qk.shape[:2]), torch.zeros_like(x)
        bounds = _bounds(row_gv)
        args = (gout.numpy(), qk.numpy(), x.numpy(), slot.numpy(), row_gv.numpy(), row_k.numpy(), mask.numpy(),
                dist.numpy(), ctx.views, alpha.numpy(), gqk.numpy(), gqe.numpy(), gx.numpy())
        if bounds is None:
            backward_serial(*args)
        else:
            with _lock():
                backward_parallel(*args, bounds)
        return gqk, gqe, gx, None, None, None, None, None, None


def supports(*tensors: torch.Tensor) -> bool:
    """Whether the fused kernels can take these tensors (CPU, float32/float64, numba available)."""
    if nb is None:
        return False
    dtypes = {t.dtype for t in tensors if t.is_floating_point()}
    return all(t.device.type == "cpu" for t in tensors) and len(dtypes) == 1 and \
        dtypes <= {torch.float32, torch.float64}


def masked_attention(qk: torch.Tensor, qe: torch.Tensor, x: torch.Tensor, slot: torch.Tensor, row_gv: torch.Tensor,
                     row_k: torch.Tensor, mask: torch.Tensor, dist: torch.Tensor, views: int) -> torch.Tensor:
    """Fused masked attention over compact rows (module docstring); differentiable in ``qk``, ``qe``, ``x``.

    qk [R, h, H], qe [R, h] (query rows, sorted by view ``row_gv`` [R] int64, destination node
    ``row_k`` [R] int64); x [P, H] the kept source nodes, slot [G*V, E] int64 their rows; mask [G, N, E]
    bool and dist [G, N, E] the world graph (edge j -> k). Returns [R, h*H + 2h].
    """
    return _MaskedAttention.apply(qk, qe, x, slot.contiguous(), row_gv.contiguous(), row_k.contiguous(),
                                  mask.to(torch.bool).contiguous(), dist.to(qk.dtype).contiguous(), views)
