"""The "MARL" encoder of thesis Table 4.4 (SPEC 7): no graph transformer, an MLP on the mean of the neighbours.

Same inputs and output as :class:`~spacemarl.models.graph_encoder.GraphEncoder` (``[*, N, hidden]``, agent
i's embedding in its own view), so it drops into the graph actor and critic (``model.graph_encoder=mean``).
Agent i's embedding is ``MLP([x_i, mean over j in N(i) of x_j])`` with x = [node features, one-hot entity
type] and N(i) the in-neighbours of the edge mask as the networks receive it (the async env keeps only
agent-agent edges between agents acting at the same step, and the actor's activity masks drop the rest);
an agent with no neighbour gets a zero mean. Communication is one hop, with equal weights.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn


class MeanNeighbourEncoder(nn.Module):
    """[x_i, masked mean of x_j over i's in-neighbours] -> Linear -> ReLU -> Linear -> ReLU (width ``hidden``)."""

    def __init__(self, node_features: int = 6, n_types: int = 4, hidden: int = 16):
        super().__init__()
        self.n_types, self.hidden = n_types, hidden
        width = 2 * (node_features + n_types)
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())

    def forward(self, node_features: Tensor, node_type: Tensor, edge_mask: Tensor, edge_dist: Tensor) -> Tensor:
        """node_features [*, N, E, F], node_type [*, N, E], edge_mask [*, N, E] (into agent i) -> [*, N, hidden]."""
        n = node_features.shape[-3]
        onehot = torch.nn.functional.one_hot(node_type, self.n_types).to(node_features.dtype)
        x = torch.cat([node_features, onehot], -1)  # [*, N (view), E, F + types]
        own = torch.arange(n, device=x.device)
        x_own = x[..., own, own, :]  # node i of view i: [*, N, F + types]
        w = edge_mask.to(x.dtype).unsqueeze(-1)  # [*, N, E, 1]
        mean = (x * w).sum(-2) / w.sum(-2).clamp_min(1.0)
        return self.mlp(torch.cat([x_own, mean], -1))
