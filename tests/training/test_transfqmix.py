"""TransfQMix: learning on the toy, smoke runs (sync, async, Rover-Tower groups), exact resume, NaN
guard, and the pieces checked by hand (TD(lambda) returns, mixer monotonicity, entity masking)."""
import math
from dataclasses import replace

import pytest
import torch

from spacemarl.algorithms import transfqmix
from spacemarl.algorithms.random import RandomConfig
from spacemarl.algorithms.transfqmix import TransfAgent, TransfMixer, TransfQMixConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import AsyncEnvConfig, EnvConfig
from spacemarl.errors import ConfigError
from spacemarl.training.td_lambda import lambda_returns
from spacemarl.training.train import train
from tests.training.test_offpolicy import TOY, check_nan_loss_is_a_clear_error, check_resume_is_exact
from tests.training.test_training import _rows


def make_cfg(tmp_path, env=None, **budget):
    b = replace(BUDGETS["smoke"], **{"num_envs": 4, "total_frames": 2 * 4 * 25, "eval_episodes": 2, **budget})
    algo = TransfQMixConfig(warmup_episodes=4, batch_episodes=4, buffer_episodes=64, epsilon_anneal_frames=2000,
                            hard_update_interval_episodes=2)
    return validate(RunConfig(env=env or EnvConfig(info_mode="graph"), algorithm=algo, model=ModelConfig(name="mlp"),
                              budget=b, run_dir=str(tmp_path), logger=LoggerConfig(backends=["csv"], progress_bar=False)))


# ---------------------------------------------------------------- TD(lambda)
def by_hand(r, q_next, cont, has, gamma, lam):
    """The forward-view recursion written out per episode and step with Python floats."""
    e, t = r.shape
    out = torch.zeros(e, t)
    for i in range(e):
        g = 0.0
        for s in reversed(range(t)):
            nxt_has = bool(has[i, s + 1]) if s + 1 < t else False
            blend = (1 - lam) * float(q_next[i, s]) + lam * g if nxt_has else float(q_next[i, s])
            g = float(r[i, s]) + gamma * float(cont[i, s]) * blend
            out[i, s] = g
    return out


def test_lambda_returns_match_the_recursion_and_lambda_zero_is_one_step():
    torch.manual_seed(0)
    e, t = 3, 7
    r, q_next = torch.randn(e, t), torch.randn(e, t)
    cont = torch.ones(e, t)
    cont[1, 4] = 0.0  # episode 1 terminates at step 4
    has = torch.ones(e, t, dtype=torch.bool)
    has[0, -1] = has[2, -1] = False  # truncated at the time limit: the last step has no target
    for lam in (0.0, 0.6, 1.0):
        got = lambda_returns(r, q_next, cont, has, 0.9, lam)
        assert torch.allclose(got, by_hand(r, q_next, cont, has, 0.9, lam), atol=1e-6), lam
    one_step = r + 0.9 * cont * q_next
    assert torch.allclose(lambda_returns(r, q_next, cont, has, 0.9, 0.0), one_step)
    # lambda = 1 on episode 1: the discounted reward sum up to its termination
    mc = sum(0.9 ** k * float(r[1, k]) for k in range(5))
    assert float(lambda_returns(r, q_next, cont, has, 0.9, 1.0)[1, 0]) == pytest.approx(mc, rel=1e-5)


# ---------------------------------------------------------------- networks
def test_mixer_is_monotonic_in_every_agent_value():
    torch.manual_seed(0)
    mixer = TransfMixer({"a": 6, "b": 4}, emb=32, heads=4, depth=2, ff_mult=4)
    e, t, n = 5, 4, 3
    q = torch.randn(e, t, n, requires_grad=True)
    state = mixer.state_tokens({"a": torch.randn(e, t, 2, 6), "b": torch.randn(e, t, 1, 4)})
    live = torch.ones(e, t, n, dtype=torch.bool)
    live[0, :, 1] = False
    is_init = torch.zeros(e, t, dtype=torch.bool)
    is_init[:, 0] = True
    mixer(q, state, torch.randn(e, t, n, 32), live, is_init).sum().backward()
    assert (q.grad >= 0).all() and (q.grad > 0).any()


def test_mixer_hypernetwork_tokens_restart_at_an_episode_start():
    torch.manual_seed(0)
    mixer = TransfMixer({"a": 6}, emb=8, heads=2, depth=2, ff_mult=4)
    q, state, hid = torch.randn(2, 3, 2), mixer.state_tokens({"a": torch.randn(2, 3, 2, 6)}), torch.randn(2, 3, 2, 8)
    live = torch.ones(2, 3, 2, dtype=torch.bool)
    init = torch.tensor([[True, False, True], [True, False, False]])
    out = mixer(q, state, hid, live, init)
    alone = mixer(q[:, 2:], state[:, 2:], hid[:, 2:], live[:, 2:], torch.ones(2, 1, dtype=torch.bool))
    assert torch.allclose(out[0, 2], alone[0, 0]) and not torch.allclose(out[1, 2], alone[1, 0])


def agents_batch(n=3, e=9, b=2):
    torch.manual_seed(1)
    edge = torch.zeros(b, n, e, dtype=torch.bool)
    edge[:, 0, [1, 3]] = True  # agent 0 senses agent 1 and entity 3; entities 2, 4.. are out of its range
    edge[:, 1, 0] = True
    return {"observation": torch.randn(b, n, 6), "node_features": torch.randn(b, n, e, 6),
            "node_type": torch.randint(0, 3, (b, n, e)), "edge_mask": edge}


def test_entities_outside_the_edge_mask_change_nothing():
    net = TransfAgent(obs_dim=6, n_actions=5, emb=32, heads=4, depth=2, ff_mult=4, entity_features=6, n_types=4)
    ag = agents_batch()
    h = torch.randn(2, 3, 32)
    init = torch.zeros(2, dtype=torch.bool)
    q, h1 = net.step(ag, h, init)
    moved = dict(ag, node_features=ag["node_features"].clone())
    moved["node_features"][:, 0, [2, 4, 5]] += 10 * torch.randn(2, 3, 6)  # agent 0's out-of-range entities
    q2, h2 = net.step(moved, h, init)
    assert torch.equal(q[:, 0], q2[:, 0]) and torch.equal(h1[:, 0], h2[:, 0])
    seen = dict(ag, node_features=ag["node_features"].clone())
    seen["node_features"][:, 0, 3] += 1.0  # an entity it senses does change its values
    assert not torch.allclose(net.step(seen, h, init)[0][:, 0], q[:, 0])
    # an agent that is not live sends nothing: agent 1 changing is invisible to agent 0 once agent 1 is invalid
    valid = torch.ones(2, 3, dtype=torch.bool)
    valid[:, 1] = False
    dead = dict(ag, valid=valid)
    q3, _ = net.step(dead, h, init)
    dead2 = dict(dead, node_features=ag["node_features"].clone())
    dead2["node_features"][:, 0, 1] += 5.0
    q4, h4 = net.step(dead2, h, init)
    assert torch.equal(q3[:, 0], q4[:, 0]) and torch.equal(h4[:, 1], h[:, 1])  # and its own state is kept


def test_hidden_token_is_carried_and_sequence_equals_steps():
    net = TransfAgent(obs_dim=6, n_actions=5, emb=16, heads=2, depth=2, ff_mult=4, entity_features=6, n_types=4)
    steps = [agents_batch() for _ in range(3)]
    seq = {k: torch.stack([s[k] for s in steps], 1) for k in steps[0]}
    is_init = torch.tensor([[True, False, True], [True, False, False]])
    q_seq, h_last = net.sequence(seq, net.initial_state(2, 3), is_init)
    h, qs = net.initial_state(2, 3), []
    for t, s in enumerate(steps):
        q, h = net.step(s, h, is_init[:, t])
        qs.append(q)
    assert torch.allclose(q_seq, torch.stack(qs, 1), atol=1e-6) and torch.allclose(h_last, h, atol=1e-6)
    # the state matters: world 1 (no reset at t=2) differs from a fresh start on the same inputs
    fresh, _ = net.step(steps[2], net.initial_state(2, 3), torch.ones(2, dtype=torch.bool))
    assert torch.allclose(fresh[0], q_seq[0, 2], atol=1e-6) and not torch.allclose(fresh[1], q_seq[1, 2])


def test_only_live_rows_are_computed_and_match_computing_every_row():
    """The recurrence computes the transformer on live rows only; values and gradients equal computing every
    row and keeping h where the agent is not live (to float rounding: the row batches differ)."""
    net = TransfAgent(obs_dim=6, n_actions=5, emb=16, heads=2, depth=2, ff_mult=4, entity_features=6, n_types=4)
    steps = [agents_batch(b=4) for _ in range(4)]
    seq = {k: torch.stack([s[k] for s in steps], 1) for k in steps[0]}  # [4 episodes, 4 steps, 3 agents]
    live = torch.rand(4, 4, 3, generator=torch.Generator().manual_seed(3)) < 0.5
    live[:, 1] = False  # a step where no agent of any episode is live
    seq["active"] = live
    is_init = torch.zeros(4, 4, dtype=torch.bool)
    is_init[0, 0] = is_init[1, 2] = True  # episode 0 starts at t=0, episode 1 restarts at t=2
    h0 = torch.randn(4, 3, 16, requires_grad=True)

    def every_row(agents, h, init):  # the reference: the whole batch through the transformer, h kept where not live
        tok, mask = net.tokens(agents)
        h = torch.where(init[:, None, None], torch.zeros_like(h), h)
        h_all = net._core(h, tok, mask, torch.zeros(h.shape[:-1], dtype=torch.bool), None)
        return torch.where(agents["active"].unsqueeze(-1), h_all, h)

    q, h_last, hs = net.sequence_states(seq, h0, is_init)
    h, ref = h0, []
    for t in range(4):
        h = every_row({k: v[:, t] for k, v in seq.items()}, h, is_init[:, t])
        ref.append(h)
    ref = torch.stack(ref, 1)
    assert torch.allclose(hs, ref, atol=1e-6) and torch.allclose(h_last, h, atol=1e-6)
    assert torch.equal(hs[:, 1], hs[:, 0])  # nobody live at t=1 (and no episode start): nothing moved
    wrt = [h0, *net.parameters()]
    g_rows = torch.autograd.grad(hs.square().sum(), wrt, allow_unused=True)
    g_ref = torch.autograd.grad(ref.square().sum(), wrt, allow_unused=True)
    for a, b in zip(g_rows, g_ref):
        assert (a is None) == (b is None) and (a is None or torch.allclose(a, b, atol=1e-5))
    assert g_rows[0][0].abs().sum() == 0 and g_rows[0][2:].abs().sum() > 0  # episode 0 starts from zero


def test_only_attended_entities_are_tokens_and_match_keeping_every_entity(monkeypatch):
    """Entities no computed row attends are dropped from the tokens; values and gradients equal the agent
    with every entity a (masked) token, to float rounding (the softmax sums have fewer terms)."""
    net = TransfAgent(obs_dim=6, n_actions=5, emb=16, heads=2, depth=2, ff_mult=4, entity_features=6, n_types=4)
    g = torch.Generator().manual_seed(5)
    e, k = 4, 9  # episodes, entities
    seq = {"observation": torch.randn(e, 4, 3, 6, generator=g), "node_features": torch.randn(e, 4, 3, k, 6, generator=g),
           "node_type": torch.randint(0, 4, (e, 4, 3, k), generator=g),
           "edge_mask": torch.rand(e, 4, 3, k, generator=g) < 0.25}
    live = torch.rand(e, 4, 3, generator=g) < 0.6
    seq["edge_mask"][:, 2] = False  # a step where no row attends any entity
    seq["edge_mask"][~live] = True  # rows that are not live attend everything: they must not set K'
    seq["active"] = live
    is_init = torch.zeros(e, 4, dtype=torch.bool)
    is_init[:, 0] = True
    h0 = torch.zeros(e, 3, 16, requires_grad=True)
    sender = torch.cat([live, torch.ones(e, 4, k - 3, dtype=torch.bool)], -1).unsqueeze(-2)  # agents 0..2
    attended = (seq["edge_mask"] & sender).sum(-1)
    assert attended[~live].max() > attended[live].max() > 0
    assert net.tokens(seq)[0].shape[-2] == 1 + attended[live].max()  # K': the most a live row attends
    q, h_last, hs = net.sequence_states(seq, h0, is_init)
    every = lambda mask, rows=None: torch.arange(mask.shape[-1]).expand(mask.shape)  # noqa: E731
    monkeypatch.setattr(transfqmix, "attended_first", every)
    assert net.tokens(seq)[0].shape[-2] == 1 + k
    q_ref, h_ref, hs_ref = net.sequence_states(seq, h0, is_init)
    assert torch.allclose(q, q_ref, atol=1e-5) and torch.allclose(hs, hs_ref, atol=1e-5)
    assert torch.allclose(h_last, h_ref, atol=1e-5)
    wrt = [h0, *net.parameters()]
    loss = lambda qq, hh: (qq * live.unsqueeze(-1)).square().sum() + hh.square().sum()  # noqa: E731
    g_c = torch.autograd.grad(loss(q, hs), wrt, allow_unused=True)
    g_ref = torch.autograd.grad(loss(q_ref, hs_ref), wrt, allow_unused=True)
    for a, b in zip(g_c, g_ref):
        assert (a is None) == (b is None) and (a is None or torch.allclose(a, b, atol=1e-4))


# ---------------------------------------------------------------- runs
@pytest.mark.slow
def test_transfqmix_learns_the_toy(tmp_path):
    """One agent, ground dynamics, 150 m goal radius (the learner tests' toy), graph information;
    transf_qmix.yaml's settings except the toy's budget: a 10k-step epsilon anneal and one gradient step
    per 4 collected episodes (the update's cost is per step, not per episode). Measured greedy success
    (seed 0, 100 episodes): 0.13 / 0.07 / 0.15 / 0.06 / 0.44 / 0.89 / 1.00 at 6.4k / 12.8k / 25.6k / 32k /
    38.4k / 44.8k / 51.2k frames, 330 s on one core of a loaded 2-core machine. With a step per episode
    (A.2): 0.76 / 1.00 at 16k / 19.2k frames but 700 s."""
    algo = TransfQMixConfig(epsilon_anneal_frames=10_000, train_interval_episodes=4)
    cfg = validate(RunConfig(env=EnvConfig(info_mode="graph", **TOY), algorithm=algo, model=ModelConfig(name="mlp"),
                             run_dir=str(tmp_path),
                             budget=replace(BUDGETS["smoke"], num_envs=32, total_frames=TOY_FRAMES, eval_episodes=100,
                                            eval_every=1000, checkpoint_every=1000),
                             logger=LoggerConfig(backends=[], progress_bar=False)))
    ev = train(cfg)["final_eval"]
    rnd = train(replace(cfg, algorithm=RandomConfig(), run_dir=str(tmp_path / "r")))
    assert rnd["final_eval"]["success_rate"] < 0.3
    assert ev["success_rate"] >= 0.8, ev


TOY_FRAMES = 51_200


@pytest.mark.parametrize("env", ["sync", "async", "rover_tower"])
def test_smoke(tmp_path, env):
    from spacemarl.envs import RoverTowerConfig
    envs = {"sync": EnvConfig(info_mode="graph"), "async": AsyncEnvConfig(info_mode="graph", episode_length=25),
            "rover_tower": RoverTowerConfig()}
    summary = train(make_cfg(tmp_path, env=envs[env]))
    assert 0.0 <= summary["final_eval"]["success_rate"] <= 1.0
    rows = _rows(tmp_path / "metrics.csv")
    assert "loss/loss_td" in rows[-1] and math.isfinite(float(rows[-1]["loss/loss_td"]))


def test_resume_continues_exactly(tmp_path):
    full = make_cfg(tmp_path / "full", total_frames=4 * 4 * 25, eval_every=2, checkpoint_every=2)
    check_resume_is_exact(tmp_path, full, 2 * 4 * 25)


def test_nan_loss_is_a_clear_error(tmp_path):
    check_nan_loss_is_a_clear_error(make_cfg(tmp_path))


def test_bad_settings_are_clear_errors(tmp_path):
    base = make_cfg(tmp_path)
    with pytest.raises(ConfigError, match="mixer_emb=16"):
        validate(replace(base, algorithm=replace(base.algorithm, mixer_emb=16)))
    with pytest.raises(ConfigError, match="td_lambda"):
        validate(replace(base, algorithm=replace(base.algorithm, td_lambda=1.5)))
    with pytest.raises(ConfigError, match="heads"):
        validate(replace(base, algorithm=replace(base.algorithm, heads=0)))
