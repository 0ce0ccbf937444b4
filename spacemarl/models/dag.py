"""Directed graphs between agents, batched over worlds (GCS, :mod:`spacemarl.algorithms.gcs`): the
NOTEARS acyclicity penalty, an acyclicity test, pruning a sampled graph to a DAG, and the one-hot
inputs an agent reads from its parents. Pure functions on [..., N, N] adjacency tensors (i -> j).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor


def acyclicity(adj: Tensor) -> Tensor:
    """NOTEARS h(A) = tr(exp(A o A)) - N for adj [..., N, N] (>= 0, and 0 exactly when A's graph is a DAG)."""
    n = adj.shape[-1]
    return torch.linalg.matrix_exp(adj * adj).diagonal(dim1=-2, dim2=-1).sum(-1) - n


def is_acyclic(adj: Tensor) -> Tensor:
    """adj [..., N, N] bool (i -> j) -> [...] bool: no directed cycle (no node reaches itself)."""
    n = adj.shape[-1]
    r = adj.to(torch.float32)
    for _ in range(max(0, math.ceil(math.log2(n)))):  # paths of length <= 2^k after k squarings
        r = ((r + r @ r) > 0).to(torch.float32)
    return ~r.diagonal(dim1=-2, dim2=-1).bool().any(-1)


def prune_to_dag(sample: Tensor, score: Tensor) -> Tensor:
    """The longest prefix of ``sample``'s edges, in descending ``score``, that is acyclic ([..., N, N] bool).

    With uniform random scores this is util.py ``pruning_1`` (remove random edges until acyclic); with the
    edge probabilities, util.py ``pruning`` (remove the least likely edges first). Batched binary search.
    """
    n = sample.shape[-1]
    lead = sample.shape[:-2]
    s = sample.reshape(-1, n * n)
    key = torch.where(s, score.reshape(-1, n * n).to(torch.float32), torch.full_like(s, -math.inf, dtype=torch.float32))
    order = torch.argsort(key, dim=-1, descending=True, stable=True)
    rank = torch.empty_like(order).scatter_(-1, order, torch.arange(n * n, device=order.device).expand_as(order))
    lo = torch.zeros(s.shape[0], dtype=torch.long, device=s.device)  # the top-lo prefix is acyclic
    hi = s.sum(-1)  # every sampled edge
    for _ in range(math.ceil(math.log2(n * (n - 1) + 1)) if n > 1 else 0):
        mid = (lo + hi + 1) // 2
        ok = is_acyclic((s & (rank < mid.unsqueeze(-1))).view(-1, n, n))
        lo, hi = torch.where(ok, mid, lo), torch.where(ok, hi, mid - 1)
    return (s & (rank < lo.unsqueeze(-1))).view(*lead, n, n)


def pair_mask(live: Tensor) -> Tensor:
    """live [..., N] -> [..., N, N]: i != j and both live (the pairs that may carry an edge)."""
    n = live.shape[-1]
    eye = torch.eye(n, dtype=torch.bool, device=live.device)
    return live.unsqueeze(-1) & live.unsqueeze(-2) & ~eye


def parent_actions(dag: Tensor, action: Tensor, n_actions: int) -> Tensor:
    """dag [..., N, N] (i -> j), action [..., N] -> [..., N, N * A]: row j holds one-hot(a_i) in slot i for
    each parent i of j, zeros elsewhere (act_graph.py father_action)."""
    onehot = F.one_hot(action.clamp_min(0), n_actions).to(torch.float32)  # [..., N, A]
    return (dag.transpose(-1, -2).unsqueeze(-1).to(torch.float32) * onehot.unsqueeze(-3)).flatten(-2)


def last_action_onehot(last: Tensor, n_actions: int) -> Tensor:
    """last [..., N] long (-1: none yet) -> [..., N, A] one-hot (zeros for -1)."""
    return (last.unsqueeze(-1) == torch.arange(n_actions, device=last.device)).to(torch.float32)
