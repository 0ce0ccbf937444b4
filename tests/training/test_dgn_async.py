"""DGN in the asynchronous env (issue 14): an agent that does not act is no neighbour, and each agent
bootstraps from its own next decision (SPEC 7); the shared next-decision target (spacemarl.training.decisions) against a loop."""
from dataclasses import replace

import torch
from tensordict import TensorDict

from spacemarl.algorithms.dgn import DGNConfig, DGNNet
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import AsyncEnvConfig
from spacemarl.training.experiment import Experiment
from spacemarl.training.decisions import at_next_decision
from spacemarl.training.rollout import collect


def test_an_agent_that_does_not_act_is_no_neighbour():
    torch.manual_seed(0)
    net = DGNNet(obs_dim=6, n_actions=5, hidden=16, heads=4, layers=2, feature_norm=False)
    obs = torch.randn(1, 3, 6)
    edge = torch.ones(1, 3, 3, dtype=torch.bool)  # everyone within range of everyone
    active = torch.tensor([[True, True, False]])
    agents = {"observation": obs, "edge_mask": edge, "active": active, "valid": torch.ones(1, 3, dtype=torch.bool)}
    q = net.q_and_attention(agents)[0]
    moved = obs.clone()
    moved[0, 2] += 1.0  # the inactive agent
    assert torch.equal(net.q_and_attention({**agents, "observation": moved})[0][0, :2], q[0, :2])
    moved = obs.clone()
    moved[0, 1] += 1.0  # an acting neighbour
    assert not torch.allclose(net.q_and_attention({**agents, "observation": moved})[0][0, 0], q[0, 0])


def test_next_decision_target_by_a_loop():
    g = torch.Generator().manual_seed(3)
    e, t, n = 3, 7, 2
    value = torch.randn(e, t, n, generator=g)
    live = torch.rand(e, t, n, generator=g) < 0.5
    valid = torch.ones(e, t, n, dtype=torch.bool)
    valid[1, 4:, 0] = False  # world 1, agent 0 finishes at step 4
    live &= valid
    terminated = torch.zeros(e, t, dtype=torch.bool)  # the replay's layout [E, T]
    terminated[2, -1] = True  # world 2 terminates; worlds 0 and 1 are cut by the time limit
    batch = TensorDict({"terminated": terminated}, batch_size=[e, t])
    future, has_next, has_target = at_next_decision(value, live, batch, valid)
    for w in range(e):
        for s in range(t):
            for i in range(n):
                later = [u for u in range(s + 1, t) if live[w, u, i]]
                assert bool(has_next[w, s, i]) == bool(later)
                if later:
                    assert future[w, s, i] == value[w, later[0], i]
                ends = (w == 1 and i == 0) or w == 2  # finished agent, terminated episode: the target is r
                assert bool(has_target[w, s, i]) == (bool(later) or ends)
    # synchronous (every step live): the one-step target, none at a time-limit cut
    f1, n1, h1 = at_next_decision(value, torch.ones(e, t, n, dtype=torch.bool), batch, torch.ones(e, t, n, dtype=torch.bool))
    assert torch.equal(f1[:, :-1], value[:, 1:]) and not n1[:, -1].any() and n1[:, :-1].all()
    assert h1[2, -1].all() and not h1[:2, -1].any()


def test_dgn_trains_on_the_async_env_with_a_target_from_the_next_decision(tmp_path):
    b = replace(BUDGETS["smoke"], num_envs=4, total_frames=2 * 4 * 20, eval_episodes=2)
    algo = DGNConfig(warmup_episodes=0, batch_episodes=4, buffer_episodes=16, double_q=False, reward_normalization=False)
    cfg = validate(RunConfig(env=AsyncEnvConfig(episode_length=20, mu_max=3), algorithm=algo,
                             model=ModelConfig(name="mlp", recurrent=False, hidden=16), budget=b, run_dir=str(tmp_path),
                             logger=LoggerConfig(backends=[], progress_bar=False)))
    ex = Experiment(cfg)
    al = ex.algorithm
    al.episodes = 1  # past the (zero) warm-up: the learner's own exploring policy
    data = collect(ex.env, al.collection_policy(), 1, al.stored_keys)
    al.update(data)
    batch = al.buffer.sample()
    gd = batch.get("agents")
    live = gd["valid"] & gd["active"]
    assert not bool(live.all())  # some agents do not act at some steps
    with torch.no_grad():
        q = al.online["q"]["agents"].q_and_attention(gd)[0]
        q_t = al.target["q"]["agents"].q_and_attention(gd)[0].max(-1).values
    chosen = q.gather(-1, gd["action"].unsqueeze(-1)).squeeze(-1)
    r = gd["reward"].squeeze(-1)
    e, t, n = live.shape
    terms = []
    for w in range(e):
        for s in range(t):
            for i in range(n):
                if not live[w, s, i]:
                    continue
                later = [u for u in range(s + 1, t) if live[w, u, i]]
                if later:
                    terms.append((chosen[w, s, i] - (r[w, s, i] + algo.gamma * q_t[w, later[0], i])) ** 2)
                elif not gd["valid"][w, -1, i] or batch["terminated"][w, -1]:
                    terms.append((chosen[w, s, i] - r[w, s, i]) ** 2)
    want = torch.stack(terms).mean()
    got = al.train_step(batch)["loss_td"]
    assert torch.allclose(got, want, rtol=1e-5), (float(got), float(want))
