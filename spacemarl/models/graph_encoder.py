"""Entity-graph encoder of SpaceMARL (SPEC 5, thesis 3.3): type embedding -> Linear -> UniMP layers.

Two backends share one set of parameters (the ``torch_geometric`` ``TransformerConv`` modules):

* ``"pyg"``: the reference; runs ``TransformerConv`` on the graph from
  :func:`spacemarl.envs.graph.to_pyg_batch` (one graph per world and agent view).
* ``"dense"``: the same math as batched masked attention over dense tensors
  ``[G, V, dst, src]`` (G worlds, V = N views, E entities). Only agents receive messages, so
  attention is computed for agent destinations only; every other node gets just its root term
  ``lin_skip(x)``. The last layer is only evaluated at the node each view is read out at (agent
  i in view i).

The dense backend runs in one of two implementations (``attention``): ``"torch"`` (tensor ops
over every node of every view, the reference, any device) or ``"fused"`` (CPU): only the nodes
that the readout reads are computed, as compact rows (node v of view v, its in-neighbours, and
theirs for earlier layers), and the masked attention over the edges runs in the numba kernels of
:mod:`spacemarl.models.attention_kernels`. ``"auto"`` picks ``"fused"`` where it can run. Both
give the same outputs and gradients to float rounding (tests/models/test_graph_encoder.py).

The encoder returns, for each agent i, the embedding of node i in its own view graph g(i).

Attention export (``forward(..., return_attention=True)``, thesis figure 4.2): also the UniMP
attention coefficients alpha of agent i's own node in view i, one tensor per layer
``[*, N (destination agent i), heads, E (source entity j)]``. alpha[..., i, h, j] is head h's
softmax weight of the message from entity j to agent i: over i's in-neighbours (the edge mask
as the encoder receives it, after the actor's activity masks) it sums to 1 per head, and it is 0
off the edges. There are no self-loops (the env's edges need 0 < |p_j - p_i|): an agent's own
state enters through the root term ``lin_skip(x_i)``, outside the softmax, so an agent with no
neighbour has an all-zero row and its update is its root term alone (SPEC 7: "attends only to
itself"). Layer l < L of node i in view i is the attention that shaped node i's input to the
readout; the other nodes' earlier-layer attention in view i is not returned. The dense backend
computes the export on its ``"torch"`` implementation whatever ``attention`` selects (the fused
kernels do not materialise alpha); the ``"pyg"`` backend reads ``TransformerConv``'s own weights.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn
from torch_geometric.nn import TransformerConv

from spacemarl.models import attention_kernels
from spacemarl.models.ops import thin_linear

BACKENDS = ("dense", "pyg")
ATTENTION = ("auto", "torch", "fused")


def _masked_softmax(scores: Tensor, mask: Tensor, has_edge: Tensor) -> Tensor:
    """Softmax over the last dim restricted to ``mask``; a row without edges (``has_edge`` False) gives 0.

    PyG semantics (``torch_geometric.utils.softmax``: softmax per destination over its incoming
    edges, an empty set contributes nothing); masked entries get the most negative finite value so
    that their weight underflows to exactly 0 and no NaN/inf reaches the backward pass.
    """
    s = scores.masked_fill(~mask, torch.finfo(scores.dtype).min)
    return torch.softmax(s, -1) * has_edge


class GraphEncoder(nn.Module):
    """Own-node embedding of every agent in its entity graph, ``[*, N, hidden]``.

    Args:
        node_features: node feature width F (6: [p_j - p_i, v_j - v_i, goal_j - p_i]).
        n_types: number of entity types (agent, goal, obstacle, noise_agent).
        type_embed_dim: width of the learned entity-type embedding.
        hidden: width of the embedding layer and of every UniMP layer.
        heads: attention heads per UniMP layer (averaged: ``concat=False``).
        layers: number of UniMP (TransformerConv) layers = message-passing hops.
        backend: ``"dense"`` (fast) or ``"pyg"`` (reference); same parameters, same outputs.
        attention: the dense backend's implementation, ``"auto"``, ``"torch"`` or ``"fused"`` (module
            docstring); an attribute, changeable after construction.
    """

    def __init__(self, node_features: int = 6, n_types: int = 4, type_embed_dim: int = 3, hidden: int = 16,
                 heads: int = 3, layers: int = 2, backend: str = "dense", attention: str = "auto"):
        super().__init__()
        if backend not in BACKENDS:
            raise ValueError(f"backend={backend!r}; valid: {', '.join(BACKENDS)}")
        self.attention = attention
        if layers < 1:
            raise ValueError(f"layers={layers}; need at least 1 message-passing layer")
        self.node_features, self.hidden, self.heads, self.n_layers = node_features, hidden, heads, layers
        self.backend = backend
        self.type_embed = nn.Embedding(n_types, type_embed_dim)
        self.embed = nn.Linear(node_features + type_embed_dim, hidden)
        self.convs = nn.ModuleList(
            TransformerConv(hidden, hidden, heads=heads, concat=False, edge_dim=1, root_weight=True)
            for _ in range(layers))

    # ------------------------------------------------------------------ public
    def forward(self, node_features: Tensor, node_type: Tensor, edge_mask: Tensor, edge_dist: Tensor,
                return_attention: bool = False) -> Tensor | tuple[Tensor, list[Tensor]]:
        """Inputs as the env emits them: ``node_features`` [*, N, E, F], ``node_type`` [*, N, E],
        ``edge_mask`` [*, N, E] (edge from entity j into agent k), ``edge_dist`` [*, N, E].
        Returns [*, N, hidden]: agent i's node embedding in view i; with ``return_attention``,
        (embeddings, [alpha per layer, each [*, N, heads, E]]) (module docstring)."""
        *lead, n, e, f = node_features.shape
        if f != self.node_features:
            raise ValueError(f"node_features has {f} features per node, encoder expects {self.node_features}")
        if node_type.shape[-2:] != (n, e) or edge_mask.shape[-2:] != (n, e) or edge_dist.shape[-2:] != (n, e):
            raise ValueError(f"node_type/edge_mask/edge_dist must end in (N, E)=({n}, {e}); got "
                             f"{tuple(node_type.shape)}, {tuple(edge_mask.shape)}, {tuple(edge_dist.shape)}")
        edge_mask = edge_mask.to(torch.bool)
        if return_attention:
            att: list[Tensor] = []
            if self.backend == "pyg":
                out = self._forward_pyg(node_features, node_type, edge_mask, edge_dist, att)
            else:  # the torch implementation, whatever ``attention`` selects (the kernels keep no alpha)
                out = self._forward_dense(node_features.reshape(-1, n, e, f), node_type.reshape(-1, n, e),
                                          edge_mask.reshape(-1, n, e), edge_dist.reshape(-1, n, e), att)
            return out.reshape(*lead, n, self.hidden), [a.reshape(*lead, n, self.heads, e) for a in att]
        if self.backend == "pyg":
            out = self._forward_pyg(node_features, node_type, edge_mask, edge_dist)
        elif self._use_fused(node_features):
            out = self._forward_compact(node_features.reshape(-1, n, e, f), node_type.reshape(-1, n, e),
                                        edge_mask.reshape(-1, n, e), edge_dist.reshape(-1, n, e))
        else:
            out = self._forward_dense(node_features.reshape(-1, n, e, f), node_type.reshape(-1, n, e),
                                      edge_mask.reshape(-1, n, e), edge_dist.reshape(-1, n, e))
        return out.reshape(*lead, n, self.hidden)

    @property
    def attention(self) -> str:
        return self._attention

    @attention.setter
    def attention(self, value: str) -> None:
        if value not in ATTENTION:
            raise ValueError(f"attention={value!r}; valid: {', '.join(ATTENTION)}")
        if value == "fused" and not attention_kernels.available():
            raise ValueError("attention='fused' needs numba; use attention='auto' or 'torch'")
        self._attention = value

    def _use_fused(self, x: Tensor) -> bool:
        if self.attention == "torch":
            return False
        ok = attention_kernels.supports(x)
        if self.attention == "fused" and not ok:
            raise ValueError(f"attention='fused' runs on CPU float32/float64 tensors, got {x.device} {x.dtype}")
        return ok

    def node_input(self, node_features: Tensor, node_type: Tensor, thin: bool = False) -> Tensor:
        """Embedding layer: ReLU(Linear([features, type_embedding])), [..., hidden].

        ``thin``: the linear's weight gradient as :func:`spacemarl.models.ops.thin_linear` (same numbers)."""
        # Linear([f, emb(type)]) = W_f f + (W_t emb)[type] + b: the type part as a one-hot product
        # (the same numbers as nn.Embedding, with a much cheaper backward than an index scatter).
        n_f = node_features.shape[-1]
        w_type = self.embed.weight[:, n_f:] @ self.type_embed.weight.T  # [hidden, n_types]
        weight = torch.cat([self.embed.weight[:, :n_f], w_type], 1)
        onehot = torch.nn.functional.one_hot(node_type, self.type_embed.num_embeddings).to(node_features.dtype)
        linear = thin_linear if thin else torch.nn.functional.linear
        return torch.relu(linear(torch.cat([node_features, onehot], -1), weight, self.embed.bias))

    # ------------------------------------------------------------------ reference backend
    def _forward_pyg(self, node_features: Tensor, node_type: Tensor, edge_mask: Tensor, edge_dist: Tensor,
                     att: list[Tensor] | None = None) -> Tensor:
        from spacemarl.envs.graph import to_pyg_batch
        n, e = node_features.shape[-3], node_features.shape[-2]
        g = to_pyg_batch(node_features, node_type, edge_mask, edge_dist)
        x = self.node_input(g.x, g.node_type)
        edge_attr = g.edge_attr.to(x.dtype)
        own = torch.arange(n, device=x.device)
        for conv in self.convs:
            if att is None:
                x = conv(x, g.edge_index, edge_attr)
            else:  # PyG's own coefficients, scattered to [graphs, E (dst), E (src), heads]
                x, (index, alpha) = conv(x, g.edge_index, edge_attr, return_attention_weights=True)
                dense = alpha.new_zeros(x.shape[0] // e, e, e, self.heads)
                src, dst = index
                dense[dst // e, dst % e, src % e] = alpha
                att.append(dense.view(-1, n, e, e, self.heads)[:, own, own].transpose(-1, -2))  # [G, N, h, E]
            x = torch.relu(x)
        x = x.view(-1, n, e, self.hidden)
        return x[:, own, own]  # node i of view i

    # ------------------------------------------------------------------ dense backend
    def _forward_dense(self, node_features: Tensor, node_type: Tensor, edge_mask: Tensor, edge_dist: Tensor,
                       att: list[Tensor] | None = None) -> Tensor:
        """[G, V=N, E, F] -> [G, N, hidden]; the world graph (mask, dist [G, N, E]) is shared by all views.
        ``att``: a list that receives each layer's alpha of node i in view i, [G, N, heads, E]."""
        n = node_features.shape[1]
        x = self.node_input(node_features, node_type)  # [G, V, E, H]
        dist = edge_dist.to(x.dtype)
        own = torch.arange(n, device=x.device)
        for conv in self.convs[:-1]:
            x = torch.relu(self._dense_layer(conv, x, edge_mask, dist, n, att))
            if att is not None:
                att[-1] = att[-1][:, own, own]  # [G, V, N, h, E] -> node v of view v
        out = torch.relu(self._dense_readout(self.convs[-1], x, edge_mask, dist, own, att))
        if att is not None:
            att[-1] = att[-1][:, :, 0]  # [G, V, 1, h, E] -> [G, N, h, E]
        return out

    def _fused_weights(self, conv: TransformerConv) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """TransformerConv weights folded for the dense path (h heads, H inputs, C outputs).

        score_h(i, j) = q_h(x_i) . (k_h(x_j) + d_ij w_h) / sqrt(C), q_h = Wq_h x + bq_h, k_h = Wk_h x + bk_h.
        Terms constant in j cancel in the softmax, so score_h = [Wk_h^T q_h(x_i)] . x_j + d_ij [w_h . q_h(x_i)]
        (scaled): one query linear ``x_i -> (h*H | h)``, keys = the raw features x_j. Values are linear,
        so the head-mean of sum_j a_ihj (Wv_h x_j + bv_h + d_ij w_h) is one linear map of
        (sum_j a_ihj x_j, sum_j a_ihj, sum_j a_ihj d_ij); the root term ``lin_skip`` joins it.
        Returns (query weight [h*H + h, H], query bias [h*H + h], out weight [C, H + h*H + 2h], out bias [C]).
        Without autograd (rollouts, evaluation) the fast path keeps the result until a parameter of ``conv``
        changes (its storage or version counter).
        """
        if not torch.is_grad_enabled() and self.attention != "torch":
            key = tuple((p.data_ptr(), p._version) for p in conv.parameters())
            cached = getattr(conv, "_spacemarl_folded", None)
            if cached is not None and cached[0] == key:
                return cached[1]
            folded = self._fold(conv)
            conv._spacemarl_folded = (key, folded)
            return folded
        return self._fold(conv)

    def _fold(self, conv: TransformerConv) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The computation of :meth:`_fused_weights`."""
        h, c = self.heads, conv.out_channels
        scale = 1.0 / math.sqrt(c)
        wq = conv.lin_query.weight.view(h, c, -1)  # [h, C, H]
        bq = conv.lin_query.bias.view(h, c)
        wk = conv.lin_key.weight.view(h, c, -1)  # [h, C, H]
        w_e = conv.lin_edge.weight.view(h, c)  # edge embedding = d * w_e (edge_dim 1, no bias)
        q_w = torch.cat([torch.einsum("hcx,hcy->hxy", wk, wq).reshape(-1, wq.shape[-1]),  # Wk_h^T Wq_h
                         torch.einsum("hc,hcy->hy", w_e, wq)], 0) * scale
        q_b = torch.cat([torch.einsum("hcx,hc->hx", wk, bq).reshape(-1), (w_e * bq).sum(-1)], 0) * scale
        wv = conv.lin_value.weight.view(h, c, -1)  # [h, C, H]
        bv = conv.lin_value.bias.view(h, c)
        o_w = torch.cat([conv.lin_skip.weight, wv.permute(1, 0, 2).reshape(c, -1) / h, bv.T / h, w_e.T / h], 1)
        return q_w, q_b, o_w, conv.lin_skip.bias

    def _attend(self, q: Tensor, x: Tensor, d: Tensor, mask: Tensor, att: list[Tensor] | None = None) -> Tensor:
        """Masked attention of destination rows over source nodes of each view.

        q [GV, R, h*H + h] (R destination rows), x [GV, E, H], d and mask broadcastable to
        [G, V, R, h, E] after viewing scores as such (callers pass them shaped for that).
        Returns [GV, R, h*H + 2h]: per head (sum_j a x_j, sum_j a, sum_j a d); ``att`` receives alpha
        [G, V, R, h, E].
        """
        gv, r, _ = q.shape
        h, hid = self.heads, x.shape[-1]
        g = d.shape[0]
        qk, qe = q[..., :h * hid].reshape(gv, r * h, hid), q[..., h * hid:]
        scores = torch.bmm(qk, x.transpose(1, 2)).view(g, -1, r, h, x.shape[1])
        scores = torch.addcmul(scores, qe.reshape(g, -1, r, h, 1), d)  # + d_ij (w_h . q_h(x_i))
        has_edge = mask.any(-1, keepdim=True)
        alpha = _masked_softmax(scores, mask, has_edge)  # [G, V, R, h, E]
        if att is not None:
            att.append(alpha)
        z = torch.bmm(alpha.view(gv, r * h, -1), x).view(gv, r, h * hid)
        a_sum = has_edge.to(x.dtype).expand(g, scores.shape[1], r, h, 1).reshape(gv, r, h)  # sum_j a = 1 or 0
        return torch.cat([z, a_sum, (alpha * d).sum(-1).view(gv, r, h)], -1)

    def _dense_layer(self, conv: TransformerConv, x: Tensor, mask: Tensor, dist: Tensor, n: int,
                     att: list[Tensor] | None = None) -> Tensor:
        """One TransformerConv update of every node of every view; x [G, V, E, H] -> [G, V, E, C]."""
        g, v, e, hid = x.shape
        q_w, q_b, o_w, o_b = self._fused_weights(conv)
        xf = x.reshape(g * v, e, hid)
        xa = xf[:, :n]  # agent nodes: the only destinations
        q = torch.nn.functional.linear(xa, q_w, q_b)  # [GV, N, h*H + h]
        feats = self._attend(q, xf, dist.view(g, 1, n, 1, e), mask.view(g, 1, n, 1, e), att)
        agents = torch.nn.functional.linear(torch.cat([xa, feats], -1), o_w, o_b)  # [GV, N, C]
        others = conv.lin_skip(xf[:, n:])  # non-agents receive nothing: root term only
        return torch.cat([agents, others], 1).view(g, v, e, -1)

    def _dense_readout(self, conv: TransformerConv, x: Tensor, mask: Tensor, dist: Tensor, own: Tensor,
                       att: list[Tensor] | None = None) -> Tensor:
        """TransformerConv update of node i in view i only; x [G, V, E, H] -> [G, N, C]."""
        g, v, e, hid = x.shape
        q_w, q_b, o_w, o_b = self._fused_weights(conv)
        xf = x.reshape(g * v, e, hid)
        xo = x[:, own, own].reshape(g * v, 1, hid)  # node i of view i
        q = torch.nn.functional.linear(xo, q_w, q_b)  # [GV, 1, h*H + h]
        feats = self._attend(q, xf, dist.view(g, v, 1, 1, e), mask.view(g, v, 1, 1, e), att)  # row i of the graph
        return torch.nn.functional.linear(torch.cat([xo, feats], -1), o_w, o_b).view(g, v, -1)

    # ------------------------------------------------------------------ dense backend, compact rows
    def _needed(self, edge_mask: Tensor, n: int) -> list[Tensor]:
        """Per layer input level (0 = embedding layer .. L-1 = readout input), the nodes that level must
        hold, bool [G, V, E]: the readout of view v reads node v and v's in-neighbours; a level below
        also holds the in-neighbours of every agent above it (only agents receive messages)."""
        e = edge_mask.shape[-1]
        need = edge_mask | torch.eye(n, e, dtype=torch.bool, device=edge_mask.device)  # views v = agents
        needs = [need]
        graph = edge_mask.to(torch.float32)
        for _ in range(self.n_layers - 1):
            reach = torch.bmm(needs[0][..., :n].to(torch.float32), graph) > 0  # [G, V, E]
            needs.insert(0, needs[0] | reach)
        return needs

    def plan(self, edge_mask: Tensor, n: int) -> "CompactPlan":
        """The compact path's index bookkeeping for the world graph ``edge_mask`` [G, N, E] (bool); it
        depends on nothing else (not on features or weights). The last plan is kept and reused while the
        graph is the same (compared by value: the epochs of an update, the actor and the critic)."""
        cached = _PLAN_CACHE.get("last")
        if cached is not None and cached.fits(edge_mask, self.n_layers):
            return cached
        plan = CompactPlan.build(self._needed(edge_mask, n), edge_mask, self.n_layers)
        _PLAN_CACHE["last"] = plan
        return plan

    def _forward_compact(self, node_features: Tensor, node_type: Tensor, edge_mask: Tensor, edge_dist: Tensor
                         ) -> Tensor:
        """[G, V=N, E, F] -> [G, N, hidden], computing only the nodes that are read (module docstring)."""
        g, v, e, f = node_features.shape
        plan = self.plan(edge_mask, v)
        dist = edge_dist.to(node_features.dtype)
        p = plan.nodes
        # index_select, not x[idx]: its backward is index_add (advanced indexing's, an accumulating index_put,
        # is several times slower on 2 threads)
        x = self.node_input(node_features.reshape(-1, f).index_select(0, p), node_type.reshape(-1).index_select(0, p),
                            thin=True)  # [P, H]
        for conv, level in zip(self.convs, plan.levels):
            x = self._compact_update(conv, x, level, edge_mask, dist, v)
            x = torch.relu(x)
        return x.view(g, v, -1)

    def _compact_update(self, conv: TransformerConv, x: Tensor, level: "CompactLevel", edge_mask: Tensor,
                        dist: Tensor, views: int) -> Tensor:
        """TransformerConv update of the nodes of ``level`` (held in rows ``level.rows`` of x [P, H]); agents
        attend over their in-neighbours, other nodes keep their root term. Returns [len(level.rows), C]."""
        q_w, q_b, o_w, _ = self._fused_weights(conv)
        h, hid = self.heads, x.shape[-1]
        x_rows = x.index_select(0, level.rows)
        out = conv.lin_skip(x_rows)  # root term (o_w[:, :H], o_b)
        if level.n_agents == 0:
            return out
        xq = x_rows if level.agent is None else x_rows.index_select(0, level.agent)
        q = torch.nn.functional.linear(xq, q_w, q_b)  # [A, h*H + h]
        feats = attention_kernels.masked_attention(q, h, x, level.slot, level.row_gv, level.row_k, edge_mask, dist,
                                                   views)
        att = torch.nn.functional.linear(feats, o_w[:, hid:])
        return out + att if level.agent is None else out.index_add(0, level.agent, att)


class CompactLevel(NamedTuple):
    """One TransformerConv update of the compact path: the nodes it updates and where its inputs are."""

    rows: Tensor  # [R] the updated nodes' rows in the input x
    agent: Tensor | None  # positions (in rows) of the agents among them; None: all are agents
    n_agents: int
    row_gv: Tensor  # [A] view of each updated agent
    row_k: Tensor  # [A] node index of each updated agent (= its agent index)
    slot: Tensor  # [G*V, E] row in the input x of node j of view gv (-1: not held)


class CompactPlan(NamedTuple):
    """Index bookkeeping of :meth:`GraphEncoder._forward_compact` for one world graph."""

    edge_mask: Tensor  # the graph it was built for (compared by value for reuse)
    n_layers: int
    nodes: Tensor  # [P0] flat indices gv * E + j of the nodes the embedding layer computes
    levels: tuple[CompactLevel, ...]  # one per TransformerConv, the last the readout (node v of view v)

    def fits(self, edge_mask: Tensor, n_layers: int) -> bool:
        m = self.edge_mask
        return (n_layers == self.n_layers and m.shape == edge_mask.shape and m.device == edge_mask.device
                and bool(torch.equal(m, edge_mask)))

    @staticmethod
    def build(needs: list[Tensor], edge_mask: Tensor, n_layers: int) -> "CompactPlan":
        g, v, e = needs[0].shape
        dev = edge_mask.device
        held = needs[0].reshape(-1).nonzero().squeeze(1)
        levels = []
        for level in range(1, n_layers + 1):
            slot = torch.full((g * v * e,), -1, dtype=torch.long, device=dev)
            slot[held] = torch.arange(held.shape[0], device=dev)
            if level < n_layers:
                upd = needs[level].reshape(-1).nonzero().squeeze(1)
            else:  # the readout: node v of view v
                gv = torch.arange(g * v, device=dev)
                upd = gv * e + gv % v
            gv, j = upd // e, upd % e
            is_agent = j < v
            n_agents = int(is_agent.sum())
            agent = None if n_agents == upd.shape[0] else is_agent.nonzero().squeeze(1)
            levels.append(CompactLevel(rows=slot[upd], agent=agent, n_agents=n_agents,
                                       row_gv=gv if agent is None else gv[agent],
                                       row_k=j if agent is None else j[agent], slot=slot.view(g * v, e)))
            held = upd
        return CompactPlan(edge_mask.clone(), n_layers, needs[0].reshape(-1).nonzero().squeeze(1), tuple(levels))


# The last plan built (one entry: an update's epochs and its actor and critic share one graph).
_PLAN_CACHE: dict[str, CompactPlan] = {}
