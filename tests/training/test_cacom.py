"""CACOM: the LSQ quantiser against hand values, the gate's and liveness's masking, the sequence/step
equivalence, the mixer's monotonicity, gate labels, and the runs (learning on the toy, smoke runs sync
and async, exact resume, NaN guard, bad settings)."""
import math
from dataclasses import replace

import pytest
import torch

from spacemarl.algorithms.cacom import CACOMAgent, CACOMConfig, LSQQuantiser, parse_segments
from spacemarl.algorithms.random import RandomConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import AsyncEnvConfig, EnvConfig
from spacemarl.errors import ConfigError
from spacemarl.training.train import train
from tests.training.test_offpolicy import TOY, check_nan_loss_is_a_clear_error, check_resume_is_exact
from tests.training.test_training import _rows


def make_cfg(tmp_path, env=None, **budget):
    b = replace(BUDGETS["smoke"], **{"num_envs": 4, "total_frames": 2 * 4 * 25, "eval_episodes": 2, **budget})
    algo = CACOMConfig(warmup_episodes=4, batch_episodes=4, buffer_episodes=64, epsilon_anneal_frames=2000,
                       hard_update_interval_episodes=2, start_train_gate=100, train_gate_interval=50)
    return validate(RunConfig(env=env or EnvConfig(info_mode="graph"), algorithm=algo, model=ModelConfig(name="mlp"),
                              budget=b, run_dir=str(tmp_path), logger=LoggerConfig(backends=["csv"], progress_bar=False)))


# ---------------------------------------------------------------- LSQ
def test_lsq_forward_and_straight_through_gradients_match_hand_values():
    """2 bits: levels -1, 0, 1 (Q = 1). s = 0.5; x = [0.2, -0.4, 0.3, 1.2, -2.0, 0.1]."""
    quant = LSQQuantiser(bits=2)
    with torch.no_grad():
        quant.step.fill_(0.5)
    x = torch.tensor([0.2, -0.4, 0.3, 1.2, -2.0, 0.1], requires_grad=True)
    y = quant(x)
    # x/s = 0.4, -0.8, 0.6, 2.4, -4.0, 0.2 -> clip to [-1, 1] -> round -> times s
    assert torch.equal(y.detach(), torch.tensor([0.0, -0.5, 0.5, 0.5, -0.5, 0.0]))
    y.sum().backward()
    # dy/dx: 1 inside [-Q s, Q s] = [-0.5, 0.5], 0 outside
    assert torch.equal(x.grad, torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0, 1.0]))
    # dy/ds = g * (round(x/s) - x/s) inside, g * (+-Q) outside, g = 1 / sqrt(Q * numel) = 1 / sqrt(6)
    per = [0 - 0.4, -1 + 0.8, 1 - 0.6, 1.0, -1.0, 0 - 0.2]
    assert float(quant.step.grad) == pytest.approx(sum(per) / math.sqrt(6), abs=1e-6)
    # 3 bits: levels -3..3
    q3 = LSQQuantiser(bits=3)
    assert torch.equal(q3(torch.tensor([-5.0, -1.4, 0.6, 2.5, 9.0])).detach(), torch.tensor([-3.0, -1.0, 1.0, 2.0, 3.0]))


# ---------------------------------------------------------------- agent network
N, E, A, H = 3, 7, 5, 16


def agent_net(seed=0, **kw):
    torch.manual_seed(seed)
    args = dict(obs_dim=6, n_actions=A, n_agents=N, hidden=H, segments=[(1, 4), (1, 2)], encode_dim=8,
                request_dim=10, response_dim=20, ff_mult=4, bits=2, entity_features=6, n_types=3, n_entities=E)
    return CACOMAgent(**{**args, **kw})


def agents_batch(b=2, seed=1):
    g = torch.Generator().manual_seed(seed)
    edge = torch.zeros(b, N, E, dtype=torch.bool)
    edge[:, 0, [1, 3]] = True  # agent 0 senses agent 1 and entity 3
    edge[:, 1, [0, 2]] = True
    edge[:, 2, [1, 4]] = True
    return {"observation": torch.randn(b, N, 6, generator=g), "node_features": torch.randn(b, N, E, 6, generator=g),
            "node_type": torch.tensor([0, 0, 0, 1, 1, 1, 2]).expand(b, N, E),
            "edge_mask": edge, "valid": torch.ones(b, N, dtype=torch.bool), "active": torch.ones(b, N, dtype=torch.bool)}


def test_lsq_quantises_the_messages_to_three_levels():
    net = agent_net()
    ag = agents_batch()
    tok, mask = net.tokens(ag)
    feat = net.encode(tok, mask)
    req = net.make_request(feat, torch.randn(2, N, H))
    reply = net.respond(feat, mask, req)
    msg = net.messages(reply, net.candidates(None, feat.shape[:-3]))
    s = float(net.res_quant.step)
    assert set(torch.unique(msg / s).tolist()) <= {-1.0, 0.0, 1.0}
    assert set(torch.unique(req / float(net.req_quant.step)).tolist()) <= {-1.0, 0.0, 1.0}


def with_sender_changed(ag, j):
    """agent j moved: its own observation and features (what it would say) and every agent's features of
    entity j (what they would sense of it)."""
    out = {k: v.clone() for k, v in ag.items()}
    out["observation"][:, j] += 3.0
    out["node_features"][:, j] += 3.0
    out["node_features"][:, :, j] += 1.0
    return out


def test_a_gated_off_link_changes_nothing_at_the_receiver():
    net = agent_net(bits=0)  # unquantised replies: any change of the sender is visible when the link is kept
    net.gate_open.fill_(False)
    ag, h, init = agents_batch(), torch.randn(2, N, H), torch.zeros(2, dtype=torch.bool)
    with torch.no_grad():  # gate: 0 -> 1 pruned, every other link kept
        net.gate.out.weight.zero_()
        net.gate.out.bias.copy_(torch.tensor([1.0, -1.0]))
    # the gate reads the sender's features against the receiver's request: prune exactly 1 -> 0 by hooking
    orig = net.gate.forward

    def gate_prunes_1_to_0(feat, mask, request, slot=None):
        out = orig(feat, mask, request, slot).clone()  # [R, 1, N_send, 2]: a row per live (world, receiver)
        out.view(-1, N, N, 2)[:, 0, 1, :] = torch.tensor([-1.0, 1.0])  # every agent is live here
        return out
    net.gate.forward = gate_prunes_1_to_0
    # no agent senses agent 1 as an entity in this check: messages are its only channel
    ag["edge_mask"][:, :, 1] = False
    q, h1 = net.step(ag, h, init)
    q2, h2 = net.step(with_sender_changed(ag, 1), h, init)
    assert torch.equal(q[:, 0], q2[:, 0]) and torch.equal(h1[:, 0], h2[:, 0])
    assert not torch.allclose(q[:, 2], q2[:, 2])  # agent 2 still hears agent 1
    net.gate_open.fill_(True)  # before start_train_gate every link is kept: agent 0 hears agent 1 again
    q3, _ = net.step(ag, h, init)
    q4, _ = net.step(with_sender_changed(ag, 1), h, init)
    assert not torch.allclose(q3[:, 0], q4[:, 0])


def test_an_agent_that_is_not_live_changes_no_other_agents_q_and_keeps_its_state():
    net = agent_net(bits=0)
    ag, h, init = agents_batch(), torch.randn(2, N, H), torch.zeros(2, dtype=torch.bool)
    for mask_key in ("valid", "active"):
        dead = dict(ag, **{mask_key: ag[mask_key].clone()})
        dead[mask_key][:, 1] = False
        q, h1 = net.step(dead, h, init)
        q2, h2 = net.step(with_sender_changed(dead, 1), h, init)
        others = [0, 2]
        assert torch.equal(q[:, others], q2[:, others]), mask_key  # neither a message nor an entity token
        assert torch.equal(h1[:, 1], h[:, 1])  # its own GRU state is kept
    # and a live agent 1 does change them (agent 0 senses it and hears it)
    q, _ = net.step(ag, h, init)
    q2, _ = net.step(with_sender_changed(ag, 1), h, init)
    assert not torch.allclose(q[:, 0], q2[:, 0])


def test_a_non_live_receiver_gets_no_message():
    net = agent_net()
    ag = agents_batch()
    ag["active"] = ag["active"].clone()
    ag["active"][:, 2] = False
    tok, mask = net.tokens(ag)
    feat = net.encode(tok, mask)
    link = net.candidates(ag["valid"] & ag["active"], feat.shape[:-3])
    assert not link[:, 2].any() and not link[:, :, 2].any()
    assert link[:, 0, 1].all() and not link[:, 0, 0].any()


def test_sequence_equals_step_by_step():
    net = agent_net()
    net.gate_open.fill_(False)
    steps = [agents_batch(seed=s) for s in range(4)]
    steps[2]["active"] = steps[2]["active"].clone()
    steps[2]["active"][0, 1] = False
    seq = {k: torch.stack([s[k] for s in steps], 1) for k in steps[0]}
    is_init = torch.tensor([[True, False, True, False], [True, False, False, False]])
    q_seq, h_last = net.sequence(seq, net.initial_state(2, N), is_init)
    h, qs = net.initial_state(2, N), []
    for t, s in enumerate(steps):
        q, h = net.step(s, h, is_init[:, t])
        qs.append(q)
    assert torch.allclose(q_seq, torch.stack(qs, 1), atol=1e-6) and torch.allclose(h_last, h, atol=1e-6)
    # the state matters: world 1 (no reset at t=2) differs from a fresh start on the same inputs
    fresh, _ = net.step(steps[2], net.initial_state(2, N), torch.ones(2, dtype=torch.bool))
    assert torch.allclose(fresh[0], q_seq[0, 2], atol=1e-6) and not torch.allclose(fresh[1], q_seq[1, 2])


def build(cfg):
    from spacemarl.algorithms.cacom import CACOM
    from spacemarl.envs.registry import build_env
    env = build_env(cfg.env, num_envs=cfg.budget.num_envs, seed=cfg.seed)
    return CACOM(cfg, env, torch.device("cpu")), env


def test_mixer_is_monotonic_in_every_agent_value(tmp_path):
    algo, _ = build(make_cfg(tmp_path))
    mixer = algo.online["mixer"]
    q = torch.randn(5, 4, 3, requires_grad=True)
    mixer(q.unsqueeze(-1), torch.randn(5, 4, mixer.state_shape[0])).sum().backward()
    assert (q.grad >= 0).all() and (q.grad > 0).any()
    gate = {id(p) for p in algo.online["q"]["agents"].gate.parameters()}
    # the gate is trained only by its own optimiser (cacom_learner.py: gate_optimizer)
    assert not gate & {id(p) for grp in algo.optimizer.param_groups for p in grp["params"]}
    assert gate == {id(p) for grp in algo.gate_optimizer.param_groups for p in grp["params"]}


def test_gate_labels_prune_a_link_that_does_not_raise_the_receivers_value():
    """cal_gate_labels by hand: gain_i = max_a Q_i(all of k's replies on) - max_a Q_i(k silent); label 1
    (prune) iff gain <= cut_off. Computed here by two separate full steps of the network."""
    from types import SimpleNamespace

    from spacemarl.algorithms.cacom import CACOM
    algo = SimpleNamespace(a=CACOMConfig(), gate_labels=lambda *args: CACOM.gate_labels(algo, *args))
    net = agent_net()
    net.gate_open.fill_(False)
    torch.manual_seed(3)
    ag = {k: v.unsqueeze(1) for k, v in agents_batch().items()}  # [E=2, T=1, N]
    h0, is_init = torch.randn(2, N, H), torch.zeros(2, 1, dtype=torch.bool)
    with torch.no_grad():
        parts = net.sequence_parts(ag, h0, is_init)
        sender = torch.tensor([[1], [2]])
        labels, counts = algo.gate_labels(net, parts, sender)
        for w, k in ((0, 1), (1, 2)):
            step = {key: v[w:w + 1, 0] for key, v in ag.items()}
            qs = {}
            for name, keep in (("on", True), ("off", False)):
                orig = net.links

                def forced(feat, mask, request, cand, slot=None, keep=keep, orig=orig):
                    link = orig(feat, mask, request, cand, slot).clone()
                    link[..., :, k] = cand[..., :, k] & keep
                    return link
                net.links = forced
                qs[name], _ = net.step(step, h0[w:w + 1], torch.zeros(1, dtype=torch.bool))
                del net.links
            gain = qs["on"].max(-1).values - qs["off"].max(-1).values  # [1, N]
            others = [i for i in range(N) if i != k]
            assert counts[w, 0].tolist() == [i != k for i in range(N)]
            assert labels[w, 0, others].tolist() == (gain[0, others] <= 0.0).long().tolist()
        net.gate_open.fill_(True)  # before start_train_gate: every label is "keep"
        assert not algo.gate_labels(net, parts, sender)[0].any()


# ---------------------------------------------------------------- runs
@pytest.mark.slow
def test_cacom_learns_the_toy(tmp_path):
    """One agent, ground dynamics, 150 m goal radius (the learner tests' toy), graph information, the
    observation as method=cacom's segments (own state 1x4, goal offset 1x2); the original's settings except
    the toy's budget: a 10k-step epsilon anneal, one gradient step per 2 collected episodes and a target
    copy every 25 gradient steps (50 episodes; cacom.yaml: 200 with a step per episode). Measured greedy
    success (seed 0, 100 episodes): 0.13 / 0.28 / 0.80 / 0.61 / 0.92 / 0.88 / 0.93 / 0.92 / 0.96 / 0.99 /
    1.00 at 3.2k / 6.4k / 9.6k / 12.8k / 16k / 19.2k / 22.4k / 25.6k / 28.8k / 32k / 35.2k frames (146 s
    with those evaluations on one core of the loaded 2-core machine). Tried first: a step per 4 episodes
    with cacom.yaml's 200-step target copy, one observation segment: 0.14 at 40k; with 1x4,1x2 and a copy
    every 25 steps: 0.70 at 40k (raw rewards), 0.52 with standardised rewards."""
    algo = CACOMConfig(**TOY_ALGO)
    cfg = validate(RunConfig(env=EnvConfig(info_mode="graph", **TOY), algorithm=algo, model=ModelConfig(name="mlp"),
                             run_dir=str(tmp_path),
                             budget=replace(BUDGETS["smoke"], num_envs=32, total_frames=TOY_FRAMES, eval_episodes=100,
                                            eval_every=1000, checkpoint_every=1000),
                             logger=LoggerConfig(backends=[], progress_bar=False)))
    ev = train(cfg)["final_eval"]
    rnd = train(replace(cfg, algorithm=RandomConfig(), run_dir=str(tmp_path / "r")))
    assert rnd["final_eval"]["success_rate"] < 0.3
    assert ev["success_rate"] >= 0.8, ev


TOY_ALGO = dict(epsilon_anneal_frames=10_000, train_interval_episodes=2, hard_update_interval_episodes=25,
                obs_segments="1x4,1x2")
TOY_FRAMES = 28_800


@pytest.mark.parametrize("env", ["sync", "async"])
def test_smoke(tmp_path, env):
    envs = {"sync": EnvConfig(info_mode="graph"), "async": AsyncEnvConfig(info_mode="graph", episode_length=25)}
    summary = train(make_cfg(tmp_path, env=envs[env], total_frames=3 * 4 * 25))
    assert 0.0 <= summary["final_eval"]["success_rate"] <= 1.0
    rows = _rows(tmp_path / "metrics.csv")
    last = rows[-1]
    for key in ("loss/loss_td", "loss/loss_pred", "loss/comm_frequency", "loss/gate_keep_rate"):
        assert key in last and math.isfinite(float(last[key])), key
    assert 0.0 <= float(last["loss/comm_frequency"]) <= float(last["loss/gate_keep_rate"]) <= 1.0
    assert any(r.get("loss/loss_gate") not in (None, "") for r in rows)


def test_smoke_local_observation_without_graph(tmp_path):
    cfg = make_cfg(tmp_path, env=EnvConfig(info_mode="local"))
    cfg = replace(cfg, algorithm=replace(cfg.algorithm, obs_segments="2x2,1x2"))
    assert 0.0 <= train(cfg)["final_eval"]["success_rate"] <= 1.0


def test_resume_continues_exactly(tmp_path):
    full = make_cfg(tmp_path / "full", total_frames=4 * 4 * 25, eval_every=2, checkpoint_every=2)
    check_resume_is_exact(tmp_path, full, 2 * 4 * 25)


def test_nan_loss_is_a_clear_error(tmp_path):
    check_nan_loss_is_a_clear_error(make_cfg(tmp_path), "non-finite TD loss")


def test_bad_settings_are_clear_errors(tmp_path):
    base = make_cfg(tmp_path)
    bad = {"discrete_bits": (1, "discrete_bits=1"), "optimizer": ("sgd", "optimizer='sgd'.*rmsprop, adam"),
           "mi_loss_weight": (0.5, "mi_loss_weight=0.5 is not read"), "encode_dim": (0, "encode_dim"),
           "feature_normalization": (True, "feature_normalization"), "obs_segments": ("1y4", "obs_segments='1y4'")}
    for key, (value, msg) in bad.items():
        with pytest.raises(ConfigError, match=msg):
            validate(replace(base, algorithm=replace(base.algorithm, **{key: value})))
    with pytest.raises(ConfigError, match="model.recurrent"):
        validate(replace(base, model=ModelConfig(name="mlp", recurrent=False)))
    with pytest.raises(ConfigError, match="covers 4 values, the observation has 6"):
        build(replace(base, algorithm=replace(base.algorithm, obs_segments="1x4")))


def test_obs_segments_parse_and_bad_ones_are_clear_errors():
    assert parse_segments("", 6) == [(1, 6)]
    assert parse_segments("1x4,1x2", 6) == [(1, 4), (1, 2)]
    with pytest.raises(ConfigError, match="covers 8"):
        parse_segments("2x4", 6)
    with pytest.raises(ConfigError, match="count x length"):
        parse_segments("4-2", 6)
