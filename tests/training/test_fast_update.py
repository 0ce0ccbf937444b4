"""algorithm.fast_update: the first update's losses and gradients equal the reference path's (float32 rounding);
algorithm.parallel_actor_critic: the actor and critic sides on two threads give the same update bit for bit."""
from __future__ import annotations

import threading
from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict

from spacemarl.algorithms.mappo import MAPPOConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import EnvConfig
from spacemarl.errors import ConfigError
from spacemarl.training.experiment import Experiment
from spacemarl.training.rollout import collect
from tests.training.test_groups_and_masks import _insert_agent
from tests.training.toy_groups import ToyGroupsConfig


def _experiment(tmp_path, fast: bool, env, model: str, chunk: int = 10, parallel: bool | None = None) -> Experiment:
    b = replace(BUDGETS["smoke"], num_envs=6)
    cfg = validate(RunConfig(env=env, algorithm=MAPPOConfig(name="mappo", ppo_epochs=2, chunk_length=chunk,
                                                            fast_update=fast, parallel_actor_critic=parallel),
                             model=ModelConfig(name=model), budget=b, seed=3,
                             run_dir=str(tmp_path / f"{fast}-{parallel}"),
                             logger=LoggerConfig(backends=[], progress_bar=False)))
    return Experiment(cfg)


def _first_update(ex: Experiment, data: TensorDict) -> tuple[dict, list[torch.Tensor], dict]:
    """One full update; returns the first minibatch's losses per group, the gradients the optimiser's first
    step sees, and the update's statistics."""
    algo = ex.algorithm
    losses, grads = {}, []
    actor_loss, critic_loss, step = algo._actor_loss, algo._critic_loss, algo.optimizer.step

    def spy_actor(mb, g):
        out = actor_loss(mb, g)
        losses.setdefault((g, "actor"), {k: v.detach().clone() for k, v in out.items()})
        return out

    def spy_critic(mb, g, h0):
        out = critic_loss(mb, g, h0)
        losses.setdefault((g, "critic"), {k: v.detach().clone() for k, v in out.items()})
        return out

    def spy_step(*args, **kw):
        if not grads:
            grads.extend(torch.zeros_like(p) if p.grad is None else p.grad.clone()
                         for p in [*algo.actors.parameters(), *algo.critics.parameters()])
        return step(*args, **kw)

    algo._actor_loss, algo._critic_loss, algo.optimizer.step = spy_actor, spy_critic, spy_step
    stats = algo.update(data.clone())
    return losses, grads, stats


def assert_fast_update_equals_reference(tmp_path, env, model: str, edit=None, chunk: int = 10) -> None:
    old, new = _experiment(tmp_path, False, env, model, chunk), _experiment(tmp_path, True, env, model, chunk)
    for p, q in zip(old.algorithm.actors.parameters(), new.algorithm.actors.parameters()):
        assert torch.equal(p, q)  # the same seed builds the same networks
    data = collect(old.env, old.algorithm.collection_policy(), 2, old.algorithm.stored_keys)
    if edit is not None:
        data = edit(data)
    (l_old, g_old, s_old), (l_new, g_new, s_new) = _first_update(old, data), _first_update(new, data)
    assert l_old.keys() == l_new.keys()
    for g in l_old:
        for k in l_old[g]:
            torch.testing.assert_close(l_new[g][k], l_old[g][k], rtol=1e-5, atol=1e-6, msg=f"{g} {k}")
    assert len(g_old) == len(g_new) > 0
    for a, b in zip(g_new, g_old):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * max(1.0, float(b.abs().max())))
    assert any(float(b.abs().max()) > 0 for b in g_old)
    for k in s_old:  # the rest of the update (2 epochs) stays together as well
        assert s_new[k] == pytest.approx(s_old[k], rel=1e-3, abs=1e-6), k


def _inactive(data: TensorDict) -> TensorDict:
    """Random inactive steps (every agent acts at an episode's first step): GRU holds, no critic dedupe."""
    a = data.get("agents")
    inactive = torch.rand(a.batch_size, generator=torch.Generator().manual_seed(5)) < 0.3
    inactive[:, 0] = inactive[:, 25] = False
    a.set("active", ~inactive)
    return data


@pytest.mark.parametrize("model,info_mode", [("graph", "graph"), ("mlp", "global"), ("mlp", "local")])
def test_fast_update_equals_reference_update(tmp_path, model, info_mode):
    assert_fast_update_equals_reference(tmp_path, EnvConfig(info_mode=info_mode, n_agents=3, n_obstacles=2), model)


def test_fast_update_equals_reference_with_inactive_steps(tmp_path):
    assert_fast_update_equals_reference(tmp_path, EnvConfig(info_mode="graph", n_agents=3, n_obstacles=2), "graph", edit=_inactive)


def test_fast_update_equals_reference_with_an_invalid_agent(tmp_path):
    assert_fast_update_equals_reference(tmp_path, EnvConfig(info_mode="graph", n_agents=3, n_obstacles=2), "graph",
             edit=lambda d: _insert_agent(d, torch.Generator().manual_seed(3)))


def test_fast_update_equals_reference_for_two_groups(tmp_path):
    assert_fast_update_equals_reference(tmp_path, ToyGroupsConfig(), "mlp", chunk=5)


@pytest.mark.parametrize("env,model,chunk", [(EnvConfig(info_mode="graph", n_agents=3, n_obstacles=2), "graph", 10),
                                             (ToyGroupsConfig(), "mlp", 5)], ids=["graph", "two-groups"])
def test_parallel_actor_critic_is_the_same_update_bit_for_bit(tmp_path, env, model, chunk):
    """On one thread per side (the suite's setting) the two-thread update is the sequential one, bit for bit."""
    one, two = (_experiment(tmp_path, True, env, model, chunk, parallel) for parallel in (False, True))
    data = collect(one.env, one.algorithm.collection_policy(), 2, one.algorithm.stored_keys)
    threads = []
    critic_loss = two.algorithm._critic_loss
    two.algorithm._critic_loss = lambda *a: threads.append(threading.current_thread().name) or critic_loss(*a)
    (l_one, g_one, s_one), (l_two, g_two, s_two) = _first_update(one, data), _first_update(two, data)
    assert threads and all(t.startswith("critic-update") for t in threads)  # the critic ran on the worker
    assert l_one.keys() == l_two.keys() and len(g_one) == len(g_two) > 0
    for key in l_one:
        for k in l_one[key]:
            assert torch.equal(l_one[key][k], l_two[key][k]), (key, k)
    assert all(torch.equal(a, b) for a, b in zip(g_one, g_two))
    assert s_one == s_two
    for p, q in zip([*one.algorithm.actors.parameters(), *one.algorithm.critics.parameters()],
                    [*two.algorithm.actors.parameters(), *two.algorithm.critics.parameters()]):
        assert torch.equal(p, q)  # after the whole update (2 epochs)


def test_parallel_actor_critic_gradient_is_the_summed_loss_gradient(tmp_path):
    """Against an independent reference: one backward of the summed actor + critic loss over the rollout."""
    from tests.training.test_groups_and_masks import _gradients
    ex = _experiment(tmp_path, True, EnvConfig(info_mode="graph", n_agents=3, n_obstacles=2), "graph", 10, True)
    data = collect(ex.env, ex.algorithm.collection_policy(), 2, ex.algorithm.stored_keys)
    want = _gradients(ex.algorithm, data)
    _, got, _ = _first_update(ex, data)
    assert len(got) == len(want) > 0 and any(float(w.abs().max()) > 0 for w in want)
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


def test_parallel_actor_critic_on_two_threads_equals_sequential_to_rounding(tmp_path):
    """With 2 threads each side runs on 1: the sequential update on 2 threads agrees to float rounding."""
    env = EnvConfig(info_mode="graph", n_agents=3, n_obstacles=2)
    one, two = (_experiment(tmp_path, True, env, "graph", 10, parallel) for parallel in (False, True))
    data = collect(one.env, one.algorithm.collection_policy(), 2, one.algorithm.stored_keys)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        (_, g_one, s_one), (_, g_two, s_two) = _first_update(one, data), _first_update(two, data)
    finally:
        torch.set_num_threads(before)
    for a, b in zip(g_two, g_one):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    for k in s_one:
        assert s_two[k] == pytest.approx(s_one[k], rel=1e-5, abs=1e-7), k


def test_the_reference_path_stays_on_one_thread(tmp_path):
    ex = _experiment(tmp_path, False, EnvConfig(n_agents=2, n_obstacles=0), "mlp")
    assert not ex.algorithm._two_threads(2)  # auto: fast_update=false is the sequential reference


def test_parallel_actor_critic_restores_the_thread_count(tmp_path):
    ex = _experiment(tmp_path, True, EnvConfig(n_agents=2, n_obstacles=0), "mlp", parallel=True)
    data = collect(ex.env, ex.algorithm.collection_policy(), 2, ex.algorithm.stored_keys)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        halves = []
        actor_loss = ex.algorithm._actor_loss
        ex.algorithm._actor_loss = lambda mb, g: halves.append(torch.get_num_threads()) or actor_loss(mb, g)
        ex.algorithm.update(data)
        assert halves and set(halves) == {1}  # each side gets half of the threads
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_parallel_actor_critic_needs_disjoint_parameters(tmp_path):
    ex = _experiment(tmp_path, True, EnvConfig(n_agents=2, n_obstacles=0), "mlp", parallel=True)
    algo = ex.algorithm
    algo.critics["agents"].shared = algo.actors["agents"]  # the critic now holds the actor's parameters too
    with pytest.raises(ConfigError, match="parallel_actor_critic=true needs disjoint"):
        algo.update(collect(ex.env, algo.collection_policy(), 2, algo.stored_keys))
    algo.a.parallel_actor_critic = None
    assert not algo._two_threads(2)  # auto: one thread after the other
