"""Attention export of the graph encoder (issue 12 item 4, thesis figure 4.2).

``GraphEncoder(..., return_attention=True)`` -> (embeddings, [alpha per layer, [*, N, heads, E]]):
checked against PyG's own TransformerConv coefficients, a hand-written UniMP forward of a tiny
graph, and the properties (rows sum to 1 over the in-neighbours, 0 off the edges, no neighbour:
all-zero row and a root-term-only update).
"""
from __future__ import annotations

import math

import pytest
import torch

from spacemarl.models import GraphEncoder
from spacemarl.models import attention_kernels
from tests.models.helpers import encoder_pair, graph_args, graph_env, rollout


@pytest.fixture(scope="module")
def agents():
    env = graph_env(num_envs=4)
    return rollout(env, 3)["agents"]  # [4, 4, N=3, ...]; about 40% of the edges present


def test_default_unchanged_and_attention_shapes(agents):
    dense, _ = encoder_pair()
    args = graph_args(agents)
    plain = dense(*args)
    out, att = dense(*args, return_attention=True)
    assert torch.is_tensor(plain)
    torch.testing.assert_close(out, plain, atol=1e-5, rtol=1e-5)
    n, e = agents["edge_mask"].shape[-2:]
    assert len(att) == dense.n_layers == 2
    for a in att:
        assert a.shape == (*agents["edge_mask"].shape[:-2], n, dense.heads, e)


@pytest.mark.parametrize("attention", ["torch", "fused"])
def test_attention_matches_pyg_transformerconv(agents, attention):
    """Dense export (torch path even when fused is selected) == PyG TransformerConv's return_attention_weights."""
    if attention == "fused" and not attention_kernels.available():
        pytest.skip("numba not installed")
    dense, ref = encoder_pair(seed=3)
    dense.attention = attention
    args = graph_args(agents)
    out, att = dense(*args, return_attention=True)
    out_ref, att_ref = ref(*args, return_attention=True)
    torch.testing.assert_close(out, out_ref, atol=1e-5, rtol=1e-5)
    for a, b in zip(att, att_ref):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("backend", ["dense", "pyg"])
def test_rows_sum_to_one_and_zero_off_edges(agents, backend):
    dense, ref = encoder_pair(seed=1)
    enc = dense if backend == "dense" else ref
    with torch.no_grad():
        _, att = enc(*graph_args(agents), return_attention=True)
    mask = agents["edge_mask"].to(torch.bool).unsqueeze(-2)  # [*, N, 1, E]
    has = mask.any(-1)
    assert bool(has.any())
    for a in att:
        assert bool((a >= 0).all())
        assert float(a.masked_select(~mask.expand_as(a)).abs().max()) == 0.0  # exactly 0 off the edges
        s = a.sum(-1)  # [*, N, heads]
        torch.testing.assert_close(s[has.expand_as(s)], torch.ones_like(s[has.expand_as(s)]), atol=1e-6, rtol=0)
        n = a.shape[-3]
        own = torch.arange(n)
        assert float(a[..., own, :, own].abs().max()) == 0.0  # no self-loop: i never weights its own node


def _tiny_scene(isolated: bool = False):
    """2 agents, 1 goal, 1 obstacle (E = 4), one world; agent 1 hears agent 0 and the goal; agent 0
    hears agent 1 and the obstacle (or nothing when ``isolated``)."""
    torch.manual_seed(11)
    n, e = 2, 4
    nf = torch.randn(1, n, e, 6)
    nt = torch.tensor([0, 0, 1, 2]).expand(1, n, e).clone()
    mask = torch.tensor([[False, True, False, True], [True, False, True, False]]).unsqueeze(0)
    if isolated:
        mask[0, 0] = False
    dist = torch.rand(1, n, e) * mask
    return nf, nt, mask, dist


def _hand_forward(enc: GraphEncoder, nf, nt, mask, dist):
    """UniMP by hand, per view v: x'_i = W_skip x_i + mean_h sum_j a_hij (W_v x_j + W_e d_ij),
    a_hij = softmax_j over i's in-neighbours of (W_q x_i) . (W_k x_j + W_e d_ij) / sqrt(C)."""
    n, e = mask.shape[-2:]
    h, c = enc.heads, enc.hidden
    embs, alphas = [], [[] for _ in enc.convs]
    for v in range(n):
        x = enc.node_input(nf[0, v], nt[0, v])  # [E, H]
        for layer, conv in enumerate(enc.convs):
            new = conv.lin_skip(x).clone()
            for i in range(n):
                nbrs = [j for j in range(e) if mask[0, i, j]]
                a_row = torch.zeros(h, e)
                if nbrs:
                    q = conv.lin_query(x[i]).view(h, c)
                    msg = torch.zeros(h, c)
                    scores = torch.zeros(h, len(nbrs))
                    for k, j in enumerate(nbrs):
                        ed = conv.lin_edge(dist[0, i, j].view(1)).view(h, c)
                        kj = conv.lin_key(x[j]).view(h, c) + ed
                        scores[:, k] = (q * kj).sum(-1) / math.sqrt(c)
                    w = torch.exp(scores - scores.max(-1, keepdim=True).values)
                    w = w / w.sum(-1, keepdim=True)
                    for k, j in enumerate(nbrs):
                        ed = conv.lin_edge(dist[0, i, j].view(1)).view(h, c)
                        msg += w[:, k:k + 1] * (conv.lin_value(x[j]).view(h, c) + ed)
                        a_row[:, j] = w[:, k]
                    new[i] = new[i] + msg.mean(0)
                if i == v:
                    alphas[layer].append(a_row)
            x = torch.relu(new)
        embs.append(x[v])
    return torch.stack(embs).unsqueeze(0), [torch.stack(a).unsqueeze(0) for a in alphas]


@pytest.mark.parametrize("backend", ["dense", "pyg"])
def test_hand_computed_softmax_tiny_graph(backend):
    torch.manual_seed(5)
    enc = GraphEncoder(backend=backend, attention="torch")
    with torch.no_grad():  # larger weights: a clearly non-uniform softmax
        for conv in enc.convs:
            conv.lin_query.weight.mul_(4.0)
            conv.lin_key.weight.mul_(4.0)
    scene = _tiny_scene()
    with torch.no_grad():
        out, att = enc(*scene, return_attention=True)
        ref_out, ref_att = _hand_forward(enc, *scene)
    torch.testing.assert_close(out, ref_out, atol=1e-5, rtol=1e-5)
    assert len(att) == len(ref_att) == 2
    for a, b in zip(att, ref_att):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
    last = att[-1][0, 1]  # agent 1 over agent 0 and the goal
    assert float((last[:, 0] - last[:, 2]).abs().max()) > 1e-2  # the test is not a uniform split


def test_isolated_agent_attends_only_to_itself():
    """SPEC 7: an agent with no neighbour receives no message; its update is the root term alone."""
    torch.manual_seed(2)
    enc = GraphEncoder(backend="dense", attention="torch")
    nf, nt, mask, dist = _tiny_scene(isolated=True)
    with torch.no_grad():
        out, att = enc(nf, nt, mask, dist, return_attention=True)
        for a in att:
            assert float(a[0, 0].abs().max()) == 0.0
            torch.testing.assert_close(a[0, 1].sum(-1), torch.ones(enc.heads))
        x = enc.node_input(nf[0, 0, 0], nt[0, 0, 0])
        for conv in enc.convs:
            x = torch.relu(conv.lin_skip(x))
        torch.testing.assert_close(out[0, 0], x, atol=1e-6, rtol=1e-5)
        other = nf.clone()
        other[0, 0, 1:] += 5.0  # the other entities, as agent 0 sees them, change: nothing reaches it
        out2 = enc(other, nt, mask, dist)
        torch.testing.assert_close(out2[0, 0], out[0, 0])
