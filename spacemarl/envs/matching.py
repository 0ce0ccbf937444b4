"""Batched minimum-cost assignment of agents to formation targets (Hungarian matching)."""
from __future__ import annotations

import itertools

import torch

MAX_PERMUTATION_AGENTS = 6


class Assigner:
    """Exact min-cost perfect matching for a batch of square cost matrices [B, N, N].

    For N <= 6 all N! permutations are scored in one batched gather (exact and fast). For larger N
    a batched Hungarian (Jonker-Volgenant shortest augmenting path) runs vectorised over the batch.
    """

    def __init__(self, n: int, device: torch.device):
        self.n = n
        self.perms = None
        if n <= MAX_PERMUTATION_AGENTS:
            self.perms = torch.tensor(list(itertools.permutations(range(n))), dtype=torch.long, device=device)
            self.rows = torch.arange(n, device=device)

    def __call__(self, cost: torch.Tensor) -> torch.Tensor:
        """Return col [B, N]: the target index assigned to each agent (row)."""
        if self.perms is not None:
            total = cost[:, self.rows, self.perms].sum(-1)  # [B, P]
            return self.perms[total.argmin(-1)]
        return hungarian(cost)


def hungarian(cost: torch.Tensor) -> torch.Tensor:
    """Batched Hungarian algorithm (shortest augmenting paths with potentials), exact.

    Loops run over rows and augmenting-path steps (at most N each), every operation is vectorised
    over the batch; worlds that have finished a phase are masked out.
    """
    b, n, _ = cost.shape
    dev, dt = cost.device, torch.float64
    c = torch.zeros(b, n + 1, n + 1, dtype=dt, device=dev)
    c[:, 1:, 1:] = cost.to(dt)
    u = torch.zeros(b, n + 1, dtype=dt, device=dev)
    v = torch.zeros(b, n + 1, dtype=dt, device=dev)
    p = torch.zeros(b, n + 1, dtype=torch.long, device=dev)  # p[j]: row matched to column j
    way = torch.zeros(b, n + 1, dtype=torch.long, device=dev)
    ar = torch.arange(b, device=dev)
    inf = torch.finfo(dt).max
    for i in range(1, n + 1):
        p[:, 0] = i
        j0 = torch.zeros(b, dtype=torch.long, device=dev)
        minv = torch.full((b, n + 1), inf, dtype=dt, device=dev)
        used = torch.zeros(b, n + 1, dtype=torch.bool, device=dev)
        active = torch.ones(b, dtype=torch.bool, device=dev)
        while bool(active.any()):
            used[ar, j0] |= active
            i0 = p[ar, j0]
            cur = c[ar, i0] - u[ar, i0].unsqueeze(-1) - v  # [b, n+1]
            better = (~used) & (cur < minv) & active.unsqueeze(-1)
            better[:, 0] = False
            minv = torch.where(better, cur, minv)
            way = torch.where(better, j0.unsqueeze(-1), way)
            cand = torch.where(used, torch.full_like(minv, inf), minv)
            cand[:, 0] = inf
            delta, j1 = cand.min(-1)
            delta = torch.where(active, delta, torch.zeros_like(delta))
            du = torch.zeros_like(u).scatter_add_(1, p, torch.where(used, delta.unsqueeze(-1), 0.0))
            u = u + du
            v = torch.where(used, v - delta.unsqueeze(-1), v)
            minv = torch.where(~used & active.unsqueeze(-1), minv - delta.unsqueeze(-1), minv)
            j0 = torch.where(active, j1, j0)
            active = active & (p[ar, j0] != 0)
        # augment along the alternating path, vectorised over worlds
        walking = torch.ones(b, dtype=torch.bool, device=dev)
        while bool(walking.any()):
            j1 = way[ar, j0]
            p[ar, j0] = torch.where(walking, p[ar, j1], p[ar, j0])
            j0 = torch.where(walking, j1, j0)
            walking = walking & (j0 != 0)
    col_of_row = torch.zeros(b, n + 1, dtype=torch.long, device=dev)
    col_of_row.scatter_(1, p, torch.arange(n + 1, device=dev).expand(b, -1))
    return col_of_row[:, 1:] - 1
