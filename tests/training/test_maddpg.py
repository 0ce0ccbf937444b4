"""RMADDPG / MATD3: the one-agent toy, smoke, exact resume, NaN guard, the actor gradient, twin-min target."""
import math
from dataclasses import replace

import pytest
import torch

from spacemarl.algorithms.maddpg import MADDPGConfig
from spacemarl.algorithms.random import RandomConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import EnvConfig
from spacemarl.training.checkpoint import load_checkpoint
from spacemarl.training.experiment import Experiment
from spacemarl.training.ppo_update import TrainingError
from spacemarl.training.train import train
from tests.training.test_offpolicy import check_resume_is_exact


def make_cfg(tmp_path, name="rmaddpg", env=None, algo=None, **budget):
    b = replace(BUDGETS["smoke"], **{"num_envs": 8, "total_frames": 2 * 8 * 25, "eval_episodes": 4, **budget})
    return validate(RunConfig(env=env or EnvConfig(), algorithm=MADDPGConfig(name=name, **(algo or {})),
                              model=ModelConfig(name="mlp"), budget=b, run_dir=str(tmp_path),
                              logger=LoggerConfig(backends=["csv"], progress_bar=False)))


TOY = EnvConfig(info_mode="local", dynamics="ground", n_agents=1, n_obstacles=0, goal_radius_km=0.15)
SMALL = {"warmup_episodes": 4, "batch_episodes": 4, "buffer_episodes": 16}


@pytest.mark.parametrize("name, frames", [("rmaddpg", 36_000), ("matd3", 52_000)])  # measured: 1.00 from 28k / 44k
def test_tiny_problem_is_learned(tmp_path, name, frames):
    """With actor_gradient=straight_through (marlbenchmark's estimator) rmaddpg stays at 0.07 here."""
    cfg = make_cfg(tmp_path, name, TOY, {"epsilon_anneal_frames": 10_000, "feature_normalization": False},
                   num_envs=32, total_frames=frames, eval_every=1000, checkpoint_every=1000, eval_episodes=100)
    ev = train(cfg)["final_eval"]
    assert ev["success_rate"] >= 0.8, ev
    rnd = train(replace(cfg, algorithm=RandomConfig(), run_dir=str(tmp_path / "r")))
    assert rnd["final_eval"]["success_rate"] < 0.3


@pytest.mark.parametrize("name", ["rmaddpg", "matd3"])
def test_smoke_three_agents(tmp_path, name):
    cfg = make_cfg(tmp_path, name, EnvConfig(n_agents=3, info_mode="global"), SMALL)
    ev = train(cfg)["final_eval"]
    assert 0.0 <= ev["success_rate"] <= 1.0
    assert (tmp_path / "checkpoint.pt").exists() and (tmp_path / "metrics.csv").exists()
    ck = load_checkpoint(tmp_path)["algorithm"]
    assert set(ck["optimizers"]) == {"actor", "critic"}
    assert len([k for k in ck["online"] if k.startswith("critic.") and k.endswith("core.head.bias")]) == \
        (2 if name == "matd3" else 1)


@pytest.mark.parametrize("name", ["rmaddpg", "matd3"])
def test_resume_continues_exactly(tmp_path, name):
    full = make_cfg(tmp_path / "full", name, EnvConfig(n_agents=2, info_mode="global"), SMALL,
                    total_frames=4 * 8 * 25, eval_every=2, checkpoint_every=2)
    check_resume_is_exact(tmp_path, full, 2 * 8 * 25, min_updates=8)  # updates before and after the resume


def test_nan_loss_is_a_clear_error(tmp_path):
    cfg = make_cfg(tmp_path, "matd3", replace(EnvConfig(), goal_bonus=math.inf, goal_radius_km=5.0), SMALL)
    with pytest.raises(TrainingError, match="non-finite"):
        train(cfg)


def _learner(tmp_path, name, env=None, **algo):
    """An algorithm with a few episodes in its buffer, and one sampled batch."""
    ex = Experiment(make_cfg(tmp_path, name, env or EnvConfig(n_agents=2, info_mode="global"), {**SMALL, **algo}))
    from spacemarl.training.rollout import collect
    al = ex.algorithm
    al.update(collect(ex.env, al.collection_policy(), 1, al.stored_keys))  # warm-up: stored, not trained
    return al, al.buffer.sample()


def test_actor_gradient_is_straight_through_and_actor_only(tmp_path):
    al, batch = _learner(tmp_path, "rmaddpg")
    al.online.zero_grad(set_to_none=True)
    al.actor_loss(batch).backward()
    actor = [p.grad for p in al.online["actor"].parameters()]
    assert all(g is not None for g in actor) and sum(float(g.abs().sum()) for g in actor) > 0
    assert all(p.grad is None for p in al.online["critic"].parameters())
    assert all(p.requires_grad for p in al.online["critic"].parameters())  # unfrozen again


def test_actor_step_raises_q(tmp_path, monkeypatch):
    """One agent, soft actions (Q smooth in the logits): a small step against the actor loss's gradient raises
    Q(history of buffer actions, actor's action), computed here independently of ``actor_loss``."""
    import spacemarl.algorithms.maddpg as mod
    monkeypatch.setattr(mod, "gumbel_softmax_hard", lambda logits, gen, temperature: torch.softmax(logits, -1))
    al, batch = _learner(tmp_path, "rmaddpg", TOY, actor_gradient="straight_through")
    critic, is_init = al.online["critic"][0], batch.get("is_init")

    def mean_q():
        with torch.no_grad():
            state, acts, lives, _ = al._team_inputs(batch)
            _, states = critic.values(torch.cat([state, acts[0].flatten(-2)], -1), is_init)
            pol = torch.softmax(al.sequence_of(al.online["actor"]["agents"], batch.get("agents"), is_init), -1)
            return float(critic.values_after(torch.cat([state, pol.flatten(-2)], -1), al.previous_step(states)).mean())

    params = list(al.online["actor"].parameters())
    grads = torch.autograd.grad(al.actor_loss(batch), params)
    norm = torch.sqrt(sum((g ** 2).sum() for g in grads))
    before = mean_q()
    with torch.no_grad():
        for p, g in zip(params, grads):
            p -= 0.1 * g / norm
    assert mean_q() > before


def test_expected_actor_loss_by_hand(tmp_path):
    """actor_gradient=expected: -mean over live agents and steps of sum_k pi_i(k) Q(history, a_i = k, a_-i from
    the buffer), written here as a loop over agents and actions."""
    al, batch = _learner(tmp_path, "rmaddpg", EnvConfig(n_agents=2, info_mode="global"))
    assert al.a.actor_gradient == "expected"
    critic, is_init, gd = al.online["critic"][0], batch.get("is_init"), batch.get("agents")
    with torch.no_grad():
        obs = gd.get("observation").flatten(-2)
        buf = torch.nn.functional.one_hot(gd.get("action"), 5).float()  # [E, T, 2, 5]
        _, states = critic.values(torch.cat([obs, buf.flatten(-2)], -1), is_init)
        before = al.previous_step(states)
        pi = torch.softmax(al.sequence_of(al.online["actor"]["agents"], gd, is_init), -1)
        total = 0.0
        for i in range(2):
            for k in range(5):
                acts = buf.clone()
                acts[..., i, :] = torch.nn.functional.one_hot(torch.tensor(k), 5).float()
                q = critic.values_after(torch.cat([obs, acts.flatten(-2)], -1), before)
                total = total + (pi[..., i, k] * q).mean()
        want = -total / 2
        got = al.actor_loss(batch)
    assert bool(gd.get("valid").all() & gd.get("active").all())
    assert torch.allclose(got, want, atol=1e-6), (got, want)


def test_matd3_target_is_the_min_of_the_twin_critics(tmp_path):
    al, batch = _learner(tmp_path, "matd3")
    assert al.twin and al.smoothing and al.actor_interval == 2
    with torch.no_grad():
        for c, value in zip(al.target["critic"], (1.0, -2.0)):  # constant target critics
            c.core.head.weight.zero_()
            c.core.head.bias.fill_(value)
    a = al.a
    al.a = replace(a, reward_normalization=False)
    _, stats = al.critic_loss(batch)
    al.a = a
    r = batch.get(("agents", "reward")).squeeze(-1).sum(-1)
    y = r + a.gamma * (~batch.get("terminated")).to(r.dtype) * -2.0
    assert torch.allclose(stats["target_q"], y.mean())


def test_rmaddpg_updates_its_actor_and_targets_every_step_matd3_every_second(tmp_path):
    for name, pattern in (("rmaddpg", [True, True, True, True]), ("matd3", [True, False, True, False])):
        al, batch = _learner(tmp_path / name, name)
        seen = []
        for _ in range(4):
            tgt = [p.clone() for p in al.target.parameters()]
            al.train_step(batch)
            al.updates += 1
            al.update_targets()
            moved = any(not torch.equal(p, q) for p, q in zip(tgt, al.target.parameters()))
            assert moved == al._actor_updated
            seen.append(al._actor_updated)
        assert seen == pattern
