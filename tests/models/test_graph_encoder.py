"""Dense GraphEncoder == PyG TransformerConv reference on real env observations."""
from __future__ import annotations

import pytest
import torch

from spacemarl.models import GraphEncoder
from tests.models.helpers import encoder_pair, graph_args, graph_env, rollout

TOL = 1e-5


@pytest.fixture(autouse=True, params=["torch", "fused"])
def dense_attention(request, monkeypatch):
    """Every comparison runs for both implementations of the dense backend (see GraphEncoder.attention)."""
    import sys

    from tests.models import helpers

    def pair(seed: int = 0, **kw):
        dense, ref = helpers.encoder_pair(seed, **kw)
        dense.attention = request.param
        return dense, ref

    monkeypatch.setattr(sys.modules[__name__], "encoder_pair", pair)
    return request.param


def _max_diff(agents, **kw) -> float:
    dense, ref = encoder_pair(**kw)
    a, b = dense(*graph_args(agents)), ref(*graph_args(agents))
    assert a.shape == b.shape == (*agents["observation"].shape[:-1], dense.hidden)
    return (a - b).abs().max().item()


def test_same_state_dict_keys_and_backend_switch():
    dense, ref = encoder_pair()
    assert list(dense.state_dict()) == list(ref.state_dict())
    assert {k: v.shape for k, v in dense.state_dict().items()} == {k: v.shape for k, v in ref.state_dict().items()}
    with pytest.raises(ValueError, match="backend"):
        GraphEncoder(backend="sparse")


@pytest.mark.parametrize("n_agents", [3, 5])
def test_dense_matches_pyg_on_reset(n_agents):
    env = graph_env(n_agents=n_agents)
    agents = env.reset()["agents"]
    assert agents["edge_mask"].any()
    assert _max_diff(agents) < TOL


def test_dense_matches_pyg_after_random_steps_with_time_dim():
    agents = rollout(graph_env(), steps=4)["agents"]  # batch [B, T, N]
    assert agents.batch_size[:2] == (8, 5)
    assert _max_diff(agents) < TOL


def test_dense_matches_pyg_other_sizes():
    agents = rollout(graph_env(n_agents=4, n_obstacles=2, num_envs=4), steps=2)["agents"]
    assert _max_diff(agents, hidden=8, heads=2, layers=3, type_embed_dim=2) < TOL
    assert _max_diff(agents, layers=1) < TOL


def test_agents_without_edges():
    env = graph_env(num_envs=2)
    env.reset()
    st = env.physical_state()
    pos = st["agent_pos"].clone()
    pos[:, 2] = torch.tensor([30.0, -30.0])  # agent 2 isolated: no edge in or out
    agents = env.set_physical_state(agent_pos=pos)["agents"]
    assert not agents["edge_mask"][:, 2].any() and not agents["edge_mask"][..., 2].any()
    assert agents["edge_mask"][:, :2].any()
    assert _max_diff(agents) < TOL
    # no edges anywhere: only the root terms
    lonely = graph_env(num_envs=4, radius_km=1e-3).reset()["agents"]
    assert not lonely["edge_mask"].any()
    assert _max_diff(lonely) < TOL


def test_gradients_match_pyg():
    agents = rollout(graph_env(num_envs=4), steps=2)["agents"]
    dense, ref = encoder_pair()
    w = torch.randn(*agents["observation"].shape[:-1], dense.hidden)
    for enc in (dense, ref):
        (enc(*graph_args(agents)) * w).sum().backward()
    ref_grads = dict(ref.named_parameters())
    for name, p in dense.named_parameters():
        g_ref = ref_grads[name].grad
        if name.endswith("lin_key.bias"):  # cancels in the softmax: no gradient in exact arithmetic
            assert p.grad is None and g_ref.abs().max() < 1e-5
            continue
        assert p.grad is not None, name
        torch.testing.assert_close(p.grad, g_ref, rtol=1e-4, atol=1e-5, msg=name)
