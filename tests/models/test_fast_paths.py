"""The networks' fast paths equal their reference paths: fused graph encoder, fused GRU sequence, critic dedupe."""
from __future__ import annotations

import pytest
import torch

from spacemarl.config import ModelConfig
from spacemarl.models import GraphEncoder, RecurrentMLP, build_actor_critic, set_fast_paths
from spacemarl.models import attention_kernels
from spacemarl.models.actor_critic import agent_masks
from spacemarl.models.gru import gru_sequence
from tests.models.helpers import graph_args, graph_env, rollout

pytestmark = pytest.mark.skipif(not attention_kernels.available(), reason="numba not installed")


def _grads(module: torch.nn.Module) -> list[torch.Tensor | None]:
    return [None if p.grad is None else p.grad.clone() for p in module.parameters()]


def _close_grads(a: list, b: list, rel: float = 1e-5) -> None:
    assert [x is None for x in a] == [y is None for y in b]
    for x, y in zip(a, b):
        if x is not None:
            torch.testing.assert_close(x, y, rtol=rel, atol=rel * max(1.0, float(y.abs().max())))


def _encoders(layers: int, seed: int = 0) -> dict[str, GraphEncoder]:
    torch.manual_seed(seed)
    ref = GraphEncoder(layers=layers, attention="torch")
    out = {"torch": ref}
    for name, kw in (("fused", {"attention": "fused"}), ("pyg", {"backend": "pyg"})):
        out[name] = GraphEncoder(layers=layers, **kw)
        out[name].load_state_dict(ref.state_dict())
    return out


@pytest.mark.parametrize("layers", [1, 2, 3])
@pytest.mark.parametrize("n_agents,radius", [(3, 0.9), (5, 0.5), (10, 0.5)])
def test_fused_encoder_equals_dense_torch_and_pyg(layers, n_agents, radius):
    agents = rollout(graph_env(n_agents=n_agents, radius_km=radius, num_envs=6), steps=3)["agents"]
    args = list(graph_args(agents))
    mask = args[2].clone()
    mask[0, 0, 0] = False  # an agent without any edge: its attention is empty
    args[2] = mask
    assert (~mask.any(-1)).any() and mask.any()
    encs = _encoders(layers)
    weight = torch.randn(*agents.batch_size, 16, generator=torch.Generator().manual_seed(1))
    outs, grads = {}, {}
    for name, enc in encs.items():
        outs[name] = enc(*args)
        (outs[name] * weight).sum().backward()
        grads[name] = _grads(enc)
    torch.testing.assert_close(outs["fused"], outs["torch"], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(outs["fused"], outs["pyg"], rtol=1e-5, atol=1e-5)
    _close_grads(grads["fused"], grads["torch"])


def test_fused_encoder_reads_only_what_it_needs_and_nothing_else():
    """The nodes the fused path skips cannot change the output; the nodes it keeps do."""
    agents = rollout(graph_env(n_agents=4, radius_km=0.5, num_envs=6), steps=2)["agents"]
    nf, nt, mask, dist = graph_args(agents)
    enc = _encoders(2)["fused"]
    needed = enc._needed(mask.reshape(-1, 4, mask.shape[-1]), 4)[0].view(mask.shape)  # [*, V, E]
    assert (~needed).any() and needed.any()
    noise = torch.randn(nf.shape, generator=torch.Generator().manual_seed(2)) * 5
    skipped = torch.where(needed.unsqueeze(-1), nf, noise)
    torch.testing.assert_close(enc(skipped, nt, mask, dist), enc(nf, nt, mask, dist))
    kept = torch.where(needed.unsqueeze(-1), noise, nf)
    assert not torch.allclose(enc(kept, nt, mask, dist), enc(nf, nt, mask, dist))


def test_fused_attention_kernel_threads_agree(monkeypatch):
    """The multi-threaded kernels (split at view boundaries) give the serial kernels' numbers."""
    agents = rollout(graph_env(n_agents=5, radius_km=0.7, num_envs=16), steps=20)["agents"]
    args = graph_args(agents)
    enc = _encoders(2)["fused"]
    results, threads = [], torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        for min_rows in (10 ** 9, 1):
            monkeypatch.setattr(attention_kernels, "PARALLEL_MIN_ROWS", min_rows)
            enc.zero_grad()
            out = enc(*args)
            out.square().sum().backward()
            results.append((out, _grads(enc)))
    finally:
        torch.set_num_threads(threads)
    torch.testing.assert_close(results[0][0], results[1][0], rtol=0, atol=0)
    _close_grads(results[0][1], results[1][1], rel=1e-6)


def _gru_loop(cell, x, h0, init, active):
    h, outs = h0, []
    for t in range(x.shape[1]):
        h_in = torch.where(init[:, t].unsqueeze(-1), torch.zeros_like(h), h)
        h = cell(x[:, t], h_in)
        if active is not None:
            h = torch.where(active[:, t].unsqueeze(-1), h, h_in)
        outs.append(h)
    return torch.stack(outs, 1)


@pytest.mark.parametrize("with_active", [False, True])
@pytest.mark.parametrize("threaded", [False, True])
def test_fused_gru_sequence_equals_cell_loop_with_resets_and_holds(with_active, threaded, monkeypatch):
    from spacemarl.models import gru
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    cell = torch.nn.GRUCell(8, 16)
    m, t = 12, 9
    x = torch.randn(m, t, 8, generator=g, requires_grad=True)
    h0 = torch.randn(m, 16, generator=g, requires_grad=True)
    init = torch.rand(m, t, generator=g) < 0.25
    active = (torch.rand(m, t, generator=g) < 0.6) if with_active else None
    w = torch.randn(m, t, 16, generator=g)
    leaves = [x, h0, *cell.parameters()]
    results, threads = [], torch.get_num_threads()
    if threaded:  # the backward's multi-threaded per-step pass
        monkeypatch.setattr(gru, "PARALLEL_MIN_ROWS", 1)
        torch.set_num_threads(2)
    try:
        for fn in (_gru_loop, gru_sequence):
            out = fn(cell, x, h0, init, active)
            grads = torch.autograd.grad((out * w).sum() + out[:, -1].square().sum(), leaves)
            results.append((out, grads))
    finally:
        torch.set_num_threads(threads)
    torch.testing.assert_close(results[1][0], results[0][0])
    _close_grads(list(results[1][1]), list(results[0][1]))  # summation order differs: relative to each scale


def test_recurrent_mlp_fused_sequence_switch():
    torch.manual_seed(0)
    net = RecurrentMLP(7, 5)
    x, h0 = torch.randn(4, 6, 7), torch.randn(4, 64)
    init, active = torch.rand(4, 6) < 0.3, torch.rand(4, 6) < 0.7
    fused = net.forward_sequence(x, h0, init, active)
    net.fused_sequence = False
    loop = net.forward_sequence(x, h0, init, active)
    for a, b in zip(fused, loop):
        torch.testing.assert_close(a, b)


@pytest.fixture(scope="module")
def seq_agents():
    return rollout(graph_env(num_envs=4), steps=7)["agents"]  # batch [4, 8, 3]


@pytest.mark.parametrize("name", ["graph", "mlp"])
@pytest.mark.parametrize("masks", ["all_live", "inactive", "invalid", "states_differ"])
def test_critic_dedupe_equals_per_agent_core(seq_agents, name, masks):
    torch.manual_seed(0)
    _, critic = build_actor_critic(ModelConfig(name=name), obs_dim=6, n_agents=3)
    agents = seq_agents.clone()
    b, t, n = agents.batch_size
    g = torch.Generator().manual_seed(1)
    if masks == "inactive":
        agents.set("active", torch.rand(b, t, n, generator=g) < 0.7)
    if masks == "invalid":
        valid = torch.ones(b, t, n, dtype=torch.bool)
        valid[:, :, 2] = False
        agents.set("valid", valid)
    h0 = torch.randn(b, 1, 64, generator=g).expand(b, n, 64).clone()
    if masks == "states_differ":
        h0[:, 1] += 1.0
    is_init = torch.zeros(b, t, dtype=torch.bool)
    is_init[:, 0] = is_init[1, 4] = True
    results = []
    for dedupe in (True, False):
        critic.dedupe = dedupe
        critic.zero_grad()
        out, h_last, states = critic.sequence_states(agents, h0, is_init)
        (out.square().sum() + h_last.sum()).backward()
        results.append((out, h_last, states, _grads(critic)))
    critic.dedupe = True
    assert critic._can_dedupe(is_init.unsqueeze(-1).expand(b, t, n), agent_masks(agents), h0) == (masks == "all_live")
    for a, c in zip(results[0][:3], results[1][:3]):
        torch.testing.assert_close(a, c, rtol=1e-5, atol=1e-6)
    _close_grads(results[0][3], results[1][3])


def test_set_fast_paths_switches_every_network():
    actor, critic = build_actor_critic(ModelConfig(name="graph"), obs_dim=6, n_agents=3)
    assert actor.encoder.attention == "auto" and actor.core.fused_sequence and critic.dedupe
    for net in (actor, critic):
        set_fast_paths(net, False)
    assert (actor.encoder.attention, critic.encoder.attention) == ("torch", "torch")
    assert not (actor.core.fused_sequence or critic.core.fused_sequence or critic.dedupe)
    set_fast_paths(critic, True)
    assert critic.encoder.attention == "auto" and critic.core.fused_sequence and critic.dedupe
    with pytest.raises(ValueError, match="attention"):
        actor.encoder.attention = "sparse"


def test_caches_follow_the_graph_and_the_weights():
    """The compact plan is reused only for an equal graph, the folded weights only for unchanged parameters."""
    agents = rollout(graph_env(n_agents=4, radius_km=0.6, num_envs=6), steps=3)["agents"]
    first, second = graph_args(agents[:, 0]), graph_args(agents[:, 3])  # same shapes, other graphs
    assert not torch.equal(first[2], second[2])
    encs = _encoders(2)
    fused, ref = encs["fused"], encs["torch"]
    with torch.no_grad():
        for args in (first, second, first):
            torch.testing.assert_close(fused(*args), ref(*args))
        for enc in (fused, ref):  # an optimiser-like in-place update of every parameter
            for p in enc.parameters():
                p.mul_(1.1)
        torch.testing.assert_close(fused(*first), ref(*first))
        fused.load_state_dict(encs["pyg"].state_dict())
        ref.load_state_dict(encs["pyg"].state_dict())
        torch.testing.assert_close(fused(*first), ref(*first))
