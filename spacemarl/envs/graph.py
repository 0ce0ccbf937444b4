"""Dense entity graph -> torch_geometric Batch, for PyG layers."""
from __future__ import annotations

import torch


def to_pyg_batch(node_features: torch.Tensor, node_type: torch.Tensor, edge_mask: torch.Tensor,
                 edge_dist: torch.Tensor):
    """One PyG graph per (world, agent view).

    Inputs as the env emits them, with any leading batch shape [*, N, ...]:
    ``node_features`` [*, N, E, F], ``node_type`` [*, N, E], ``edge_mask`` [*, N, E] (edge from
    entity j into agent k, shared by every view), ``edge_dist`` [*, N, E].
    Returns a ``torch_geometric.data.Batch`` with ``x`` [G*E, F], ``node_type`` [G*E],
    ``edge_index`` (source, target), ``edge_attr`` [edges, 1] and ``batch``; G = prod(*) * N.
    Agent k of a view is node k of that graph.
    """
    from torch_geometric.data import Batch, Data  # noqa: F401

    *lead, n, e, f = node_features.shape
    worlds = int(torch.tensor(lead).prod()) if lead else 1
    x = node_features.reshape(worlds * n * e, f)
    ntype = node_type.reshape(worlds * n * e)
    mask = edge_mask.reshape(worlds, n, e)
    dist = edge_dist.reshape(worlds, n, e)
    w, dst, src = mask.nonzero(as_tuple=True)  # edges of each world, identical in all its views
    views = torch.arange(n, device=x.device)
    graph = (w.unsqueeze(0) * n + views.unsqueeze(1)).reshape(-1)  # [n * edges]
    dst_all, src_all = dst.repeat(n), src.repeat(n)
    edge_index = torch.stack([graph * e + src_all, graph * e + dst_all])
    edge_attr = dist[w, dst, src].repeat(n).unsqueeze(-1)
    batch = torch.arange(worlds * n, device=x.device).repeat_interleave(e)
    out = Batch(x=x, edge_index=edge_index, edge_attr=edge_attr, batch=batch)
    out.node_type = ntype
    return out
