"""RecurrentMLP, the actor/critic step/sequence API, the factory and gradient flow."""
from __future__ import annotations

import pytest
import torch

from spacemarl.config import ModelConfig
from spacemarl.models import GraphActor, GraphCritic, MLPActor, MLPCritic, RecurrentMLP, build_actor_critic
from tests.models.helpers import graph_env, rollout


@pytest.fixture(scope="module")
def seq_agents():
    return rollout(graph_env(num_envs=4), steps=5)["agents"]  # batch [4, 6, 3]


def test_sequence_equals_repeated_steps_and_resets():
    torch.manual_seed(0)
    net = RecurrentMLP(7, 5)
    m, t = 6, 8
    x, h0 = torch.randn(m, t, 7), torch.randn(m, 64)
    is_init = torch.rand(m, t) < 0.3
    out, h_last = net.forward_sequence(x, h0, is_init)
    h, outs = h0, []
    for k in range(t):
        o, h = net.forward_step(x[:, k], h, is_init[:, k])
        outs.append(o)
    torch.testing.assert_close(out, torch.stack(outs, 1))
    torch.testing.assert_close(h_last, h)
    # is_init: the state before the step is ignored (= zero state)
    init = torch.ones(m, dtype=torch.bool)
    o1, h1 = net.forward_step(x[:, 0], torch.randn(m, 64), init)
    o2, h2 = net.forward_step(x[:, 0], torch.zeros(m, 64), ~init)
    torch.testing.assert_close(o1, o2)
    torch.testing.assert_close(h1, h2)
    o3, _ = net.forward_step(x[:, 0], torch.randn(m, 64), ~init)
    assert not torch.allclose(o1, o3)


def test_non_recurrent_passes_state_through():
    net = RecurrentMLP(4, 2, recurrent=False)
    x, h = torch.randn(3, 5, 4), torch.randn(3, 64)
    out, h_last = net.forward_sequence(x, h, torch.zeros(3, 5, dtype=torch.bool))
    torch.testing.assert_close(out, net.head(net.mlp(x)))
    assert h_last is h
    assert net.forward_step(x[:, 0], h, torch.ones(3, dtype=torch.bool))[1] is h


@pytest.mark.parametrize("name", ["graph", "mlp"])
@pytest.mark.parametrize("recurrent", [True, False])
def test_agent_sequence_equals_steps(seq_agents, name, recurrent):
    torch.manual_seed(0)
    actor, critic = build_actor_critic(ModelConfig(name=name, recurrent=recurrent), obs_dim=6, n_agents=3)
    b, t, n = seq_agents.batch_size
    is_init = torch.zeros(b, t, dtype=torch.bool)
    is_init[:, 0] = True
    is_init[1, 3] = True  # a reset in the middle of world 1's chunk
    for net, d in ((actor, 5), (critic, 1)):
        h0 = torch.randn(b, n, net.state_size)
        out, h_last = net.sequence(seq_agents, h0, is_init)
        assert out.shape == (b, t, n, d) and h_last.shape == (b, n, net.state_size)
        h, outs = h0, []
        for k in range(t):
            o, h = net.step(seq_agents[:, k], h, is_init[:, k].unsqueeze(-1))  # [B, 1] is_init
            outs.append(o)
        torch.testing.assert_close(out, torch.stack(outs, 1), rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(h_last, h)
    # the critic gives every agent the same value (X_agg / concatenated observations)
    v, _ = critic.step(seq_agents[:, 0], critic.initial_state(b, n), torch.ones(b, dtype=torch.bool))
    torch.testing.assert_close(v, v[:, :1].expand_as(v))


def test_factory_types_and_errors():
    a, c = build_actor_critic(ModelConfig(), obs_dim=6)
    assert isinstance(a, GraphActor) and isinstance(c, GraphCritic) and a.encoder is not c.encoder
    assert a.encoder.backend == "dense" and a.state_size == 64 and a.out_dim == 5 and c.out_dim == 1
    a, c = build_actor_critic({"name": "graph", "graph_backend": "pyg", "graph_layers": 1}, obs_dim=6)
    assert a.encoder.backend == "pyg" and len(a.encoder.convs) == 1
    a, c = build_actor_critic(ModelConfig(name="mlp"), obs_dim=22, n_agents=4)
    assert isinstance(a, MLPActor) and isinstance(c, MLPCritic) and c.core.in_dim == 88
    with pytest.raises(ValueError, match="n_agents"):
        build_actor_critic(ModelConfig(name="mlp"), obs_dim=6)
    with pytest.raises(ValueError, match="model.name"):
        build_actor_critic(ModelConfig(name="lstm"), obs_dim=6)
    _, c = build_actor_critic(ModelConfig(critic_global_state=True), obs_dim=6, n_agents=3)
    assert c.core.in_dim == 16 + 18


def test_graph_critic_global_state(seq_agents):
    _, c = build_actor_critic(ModelConfig(critic_global_state=True), obs_dim=6, n_agents=3)
    agents = seq_agents[:, 0]
    v, h = c.step(agents, c.initial_state(4, 3), torch.ones(4, 1, dtype=torch.bool))
    assert v.shape == (4, 3, 1) and torch.isfinite(v).all()


@pytest.mark.parametrize("name", ["graph", "mlp"])
def test_gradient_reaches_every_parameter(seq_agents, name):
    torch.manual_seed(0)
    actor, critic = build_actor_critic(ModelConfig(name=name), obs_dim=6, n_agents=3)
    b, t, n = seq_agents.batch_size
    is_init = torch.zeros(b, t, dtype=torch.bool)
    for net in (actor, critic):
        out, h = net.sequence(seq_agents, torch.randn(b, n, 64), is_init)
        (out.pow(2).sum() + h.sum()).backward()
        for pname, p in net.named_parameters():
            if pname.endswith("lin_key.bias"):  # a per-destination constant of the attention scores: the
                continue  # softmax cancels it, so its gradient is exactly zero (PyG's too, up to rounding)
            assert p.grad is not None, pname
            assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, pname
