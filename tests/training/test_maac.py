"""MAAC (Actor-Attention-Critic): learning on the one-agent toy and on one Rover-Tower pair, smoke runs
on each env family, exact resume, NaN guard, and the loss pieces against independent computations
(the counterfactual baseline, the attention's masks, the next-decision targets)."""
import math
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from spacemarl.algorithms.maac import AttentionCritic, MAACConfig
from spacemarl.training.decisions import next_live_index
from spacemarl.algorithms.random import RandomConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import AsyncEnvConfig, EnvConfig
from spacemarl.envs.rover_tower import RoverTowerConfig
from spacemarl.errors import ConfigError
from spacemarl.training.checkpoint import load_checkpoint
from spacemarl.training.experiment import Experiment
from spacemarl.training.ppo_update import TrainingError
from spacemarl.training.rollout import collect
from spacemarl.training.train import train
from tests.training.test_offpolicy import check_resume_is_exact
from tests.training.test_training import _rows

MODEL = ModelConfig(name="mlp", hidden=128, recurrent=False)  # method=maac's: MAAC's MLPs of hidden 128
# a small buffer and batch, so that every iteration of a short run trains
SMALL = {"buffer_transitions": 2000, "batch_transitions": 100}


def make_cfg(tmp_path, env=None, algo=None, model=MODEL, **budget):
    b = replace(BUDGETS["smoke"], **{"num_envs": 8, "total_frames": 2 * 8 * 25, "eval_episodes": 4, **budget})
    algo = MAACConfig(**{**SMALL, **(algo or {})})
    return validate(RunConfig(env=env or EnvConfig(info_mode="local"), algorithm=algo,
                              model=model, budget=b, run_dir=str(tmp_path),
                              logger=LoggerConfig(backends=["csv"], progress_bar=False)))


TOY = EnvConfig(info_mode="local", dynamics="ground", n_agents=1, n_obstacles=0, goal_radius_km=0.15)


@pytest.mark.slow
def test_learner_learns_the_toy(tmp_path):
    """The learner tests' one-agent ground toy with every MAAC default (main.py: batch 1024, 4 updates per
    100 env steps, tau 1e-3, reward scale 100). Measured greedy success (seed 0): 0.52 at 8k frames, 0.71 at
    16k, 0.98 at 20k, 1.00 at 24k; random 0.08. With the advantage's sign flipped it fails."""
    check_learns(tmp_path, TOY, 24_000)


def check_learns(tmp_path, env, frames):
    """Every MAAC default on ``env`` for ``frames`` frames: greedy success >= 0.8 where random stays < 0.3."""
    cfg = make_cfg(tmp_path, env, {"buffer_transitions": 1_000_000, "batch_transitions": 1024},
                   num_envs=32, total_frames=frames, eval_every=1000, checkpoint_every=1000, eval_episodes=100)
    ev = train(cfg)["final_eval"]
    rnd = train(replace(cfg, algorithm=RandomConfig(), model=ModelConfig(name="mlp"), run_dir=str(tmp_path / "r")))
    assert rnd["final_eval"]["success_rate"] < 0.3
    assert ev["success_rate"] >= 0.8, ev


@pytest.mark.slow
def test_learner_learns_the_toy_in_the_async_env(tmp_path):
    """The same toy behind the async wrapper (intervals mu <= 3, 50 steps, arena unscaled): MAAC's async path
    (live masks, targets at the next decision, rewards at decisions) learns. Measured greedy success (seed
    0): 0.10 at 8k frames, 0.61 at 16k, 0.87 at 24k, 1.00 at 32k; random 0.09. It does not tell the next
    decision from the next step (bootstrapping from t + 1 also learns it); the loop tests check that."""
    env = AsyncEnvConfig(info_mode="local", dynamics="ground", n_agents=1, n_obstacles=0, goal_radius_km=0.15,
                         episode_length=50, mu_max=3, scale_arena=False)
    check_learns(tmp_path, env, 32_000)


@pytest.mark.parametrize("env", [EnvConfig(n_agents=3, info_mode="local"),
                                 AsyncEnvConfig(n_agents=3, info_mode="local", episode_length=25),
                                 RoverTowerConfig(mode="async", n_pairs=2, episode_length=25)],
                         ids=["satellite", "async_satellite", "rover_tower_async"])
def test_smoke_each_env_family(tmp_path, env):
    cfg = make_cfg(tmp_path, env, total_frames=3 * 8 * 25)
    ev = train(cfg)["final_eval"]
    assert 0.0 <= ev["success_rate"] <= 1.0
    ck = load_checkpoint(tmp_path)["algorithm"]
    groups = ["rovers", "towers"] if isinstance(env, RoverTowerConfig) else ["agents"]
    assert set(ck["optimizers"]) == {"critic", *(f"actor_{g}" for g in groups)}
    assert ck["counters"]["updates"] > 0
    rows = _rows(tmp_path / "metrics.csv")
    assert math.isfinite(float(rows[-1]["loss/loss_q"])) and math.isfinite(float(rows[-1]["loss/loss_actor"]))
    assert float(rows[-1]["loss/epsilon"]) == 0.0  # MAAC explores by sampling pi only


def test_resume_continues_exactly(tmp_path):
    """Networks, targets, the four optimisers, replay buffer and generators bit-identical after a resume."""
    full = make_cfg(tmp_path / "full", RoverTowerConfig(mode="async", n_pairs=2, episode_length=25),
                    total_frames=4 * 8 * 25, eval_every=2, checkpoint_every=2)
    check_resume_is_exact(tmp_path, full, 2 * 8 * 25, min_updates=8)


def test_nan_loss_is_a_clear_error(tmp_path):
    cfg = make_cfg(tmp_path, EnvConfig(info_mode="local", goal_bonus=math.inf, goal_radius_km=5.0),
                   {"reward_normalization": False})
    with pytest.raises(TrainingError, match="non-finite critic"):
        train(cfg)


def test_bad_settings_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="recurrent"):
        make_cfg(tmp_path, model=ModelConfig(name="mlp", hidden=128))
    with pytest.raises(ConfigError, match="attend_heads=3"):
        make_cfg(tmp_path, algo={"attend_heads": 3})
    with pytest.raises(ConfigError, match="reward_scale"):
        make_cfg(tmp_path, algo={"reward_scale": 0.0})
    with pytest.raises(ConfigError, match="steps_per_update"):
        make_cfg(tmp_path, algo={"steps_per_update": 0})


def test_update_schedule_is_num_updates_per_steps_per_update(tmp_path):
    """main.py: num_updates gradient steps each time the env-step count crosses a multiple of
    steps_per_update, once the buffer holds batch_transitions transitions."""
    ex = Experiment(make_cfg(tmp_path, algo={"batch_transitions": 300, "steps_per_update": 60, "num_updates": 3}))
    al = ex.algorithm
    seen = []
    for _ in range(3):  # 8 worlds x 25 steps = 200 env steps per iteration
        al.update(collect(ex.env, al.collection_policy(), 1, al.stored_keys))
        seen.append(al.updates)
    # 200 steps: buffer below 300 transitions, nothing; 400: 400 // 60 - 200 // 60 = 3 cycles; 600: 10 - 6 = 4
    assert seen == [0, 9, 21]


# ---------------------------------------------------------------- the pieces, by hand
def _critic(seed=0):
    torch.manual_seed(seed)
    return AttentionCritic({"rovers": 5, "towers": 3}, {"rovers": 4, "towers": 2}, hidden=16, heads=4)


def _inputs(seed=1, lead=(6,)):
    g = torch.Generator().manual_seed(seed)
    obs = {"rovers": torch.randn(*lead, 2, 5, generator=g), "towers": torch.randn(*lead, 3, 3, generator=g)}
    acts = {"rovers": F.one_hot(torch.randint(0, 4, (*lead, 2), generator=g), 4).float(),
            "towers": F.one_hot(torch.randint(0, 2, (*lead, 3), generator=g), 2).float()}
    live = {"rovers": torch.ones(*lead, 2, dtype=torch.bool), "towers": torch.ones(*lead, 3, dtype=torch.bool)}
    return obs, acts, live


@torch.no_grad()
def test_attention_matches_a_per_agent_loop():
    """The vectorised critic equals MAAC's formula written agent by agent, head by head (critics.py)."""
    critic = _critic()
    obs, acts, live = _inputs()
    live["towers"][:, 1] = False
    q, logits, _ = critic(obs, acts, live)
    groups = ["rovers", "rovers", "towers", "towers", "towers"]
    slot = [0, 1, 0, 1, 2]
    alive = torch.cat([live["rovers"], live["towers"]], -1)
    d = 16 // 4
    for b in range(6):
        for i in range(5):
            gi, si = groups[i], slot[i]
            s_i = critic.s_encoder[gi](obs[gi][b, si])
            heads = []
            for m in range(4):
                sel = critic.selector.weight[m * d:(m + 1) * d] @ s_i
                keys, vals = [], []
                for j in range(5):
                    if j == i or not alive[b, j]:
                        continue
                    gj, sj = groups[j], slot[j]
                    e_j = critic.sa_encoder[gj](torch.cat([obs[gj][b, sj], acts[gj][b, sj]]))
                    keys.append(critic.key.weight[m * d:(m + 1) * d] @ e_j)
                    vals.append(F.leaky_relu(critic.value[0].weight[m * d:(m + 1) * d] @ e_j
                                             + critic.value[0].bias[m * d:(m + 1) * d]))
                w = torch.softmax(torch.stack([sel @ k for k in keys]) / math.sqrt(d), 0)
                heads.append((w.unsqueeze(-1) * torch.stack(vals)).sum(0))
                j0 = next(j for j in range(5) if j != i and alive[b, j])
                assert float(logits[b, m, i, j0].detach()) == pytest.approx(float(sel @ keys[0]), rel=1e-4, abs=1e-5)
            want = critic.q_head[gi](torch.cat([s_i, *heads]))
            assert torch.allclose(q[gi][b, si], want, atol=1e-5)


def test_an_agent_that_is_not_live_changes_no_other_q():
    """A masked-out agent is no key and no value: changing its observation and action moves no other
    agent's Q; changing a live agent's does. An agent with no live other agent attends to nothing."""
    critic = _critic()
    obs, acts, live = _inputs()
    live["towers"][:, 2] = False
    q, _, _ = critic(obs, acts, live)
    obs2 = {g: v.clone() for g, v in obs.items()}
    acts2 = {g: v.clone() for g, v in acts.items()}
    obs2["towers"][:, 2] += 5.0
    acts2["towers"][:, 2] = acts2["towers"][:, 2].flip(-1)
    q2, _, _ = critic(obs2, acts2, live)
    assert torch.equal(q["rovers"], q2["rovers"]) and torch.equal(q["towers"][:, :2], q2["towers"][:, :2])
    obs2["towers"][:, 0] += 5.0  # a live agent: the others' Q move
    q3, _, _ = critic(obs2, acts2, live)
    assert not torch.allclose(q["rovers"], q3["rovers"])
    # alone: every other agent masked, its Q is the head on [s_i, 0]
    alone = {"rovers": torch.tensor([[True, False]] * 6), "towers": torch.zeros(6, 3, dtype=torch.bool)}
    qa, _, _ = critic(obs, acts, alone)
    s0 = critic.s_encoder["rovers"](obs["rovers"][:, 0])
    assert torch.allclose(qa["rovers"][:, 0], critic.q_head["rovers"](torch.cat([s0, torch.zeros_like(s0)], -1)))


def test_counterfactual_baseline_and_actor_loss_by_a_loop(tmp_path):
    """Actor loss = mean over live agents of log pi(a) (log pi(a) / scale - (Q(a) - sum_b pi(b) Q(b))), with
    Q(b) evaluated by re-running the critic once per alternative action b of agent i, the others' sampled
    actions fixed; plus 1e-3 mean logit^2."""
    al, batch = _learner(tmp_path, AsyncEnvConfig(n_agents=3, info_mode="local", episode_length=25))
    assert not bool((batch["agents", "active"]).all())  # steps that are not live leave the mean
    gen_state = al.explore_gen.get_state()
    losses = al.actor_losses(batch)
    al.explore_gen.set_state(gen_state)  # the same samples again
    obs, _, live = al._inputs(batch)
    logits, idx, onehot = al._sample(al.online, obs)
    g, (e, t, n), k = "agents", idx["agents"].shape, al.n_actions["agents"]
    terms = torch.zeros(e, t, n)
    with torch.no_grad():
        for i in range(n):
            qs = []
            for b in range(k):
                alt = onehot[g].clone()
                alt[:, :, i] = F.one_hot(torch.tensor(b), k).float()
                qs.append(al.online["critic"](obs, {g: alt}, live)[0][g][:, :, i, b])  # Q_i(b), others fixed
            qs = torch.stack(qs, -1)  # [E, T, k]
            pi = torch.softmax(logits[g][:, :, i], -1)
            logp_a = torch.log(pi.gather(-1, idx[g][:, :, i, None]).squeeze(-1))
            adv = qs.gather(-1, idx[g][:, :, i, None]).squeeze(-1) - (pi * qs).sum(-1)
            terms[:, :, i] = logp_a * (logp_a / al.a.reward_scale - adv)
    m = live[g].float()
    want = (terms * m).sum() / m.sum() + 1e-3 * ((logits[g] ** 2).mean(-1) * m).sum() / m.sum()
    assert float(losses[g]) == pytest.approx(float(want), rel=1e-4)


def test_next_live_index_by_a_loop():
    g = torch.Generator().manual_seed(0)
    live = torch.rand(3, 9, 4, generator=g) < 0.4
    nxt = next_live_index(live)
    for b in range(3):
        for t in range(9):
            for i in range(4):
                later = [u for u in range(t + 1, 9) if live[b, u, i]]
                assert int(nxt[b, t, i]) == (later[0] if later else 9)


def _learner(tmp_path, env=None):
    """The algorithm with one iteration's episodes in its buffer, and one sampled batch."""
    ex = Experiment(make_cfg(tmp_path, env or EnvConfig(n_agents=3, info_mode="local")))
    al = ex.algorithm
    data = collect(ex.env, al.collection_policy(), 1, al.stored_keys)
    al.buffer.extend(data.select(*[(g, k) for g in al.groups for k in ("observation", "action", "reward", "valid",
                                                                       "active")], "is_init", "done", "terminated"),
                     al.groups)
    return al, al.buffer.sample()


def test_soft_td_target_bootstraps_at_the_next_decision(tmp_path):
    """y_i(t) = r_i(t) + gamma Q'_i(t') - log pi'_i(t') / reward_scale at agent i's next live step t', by a
    loop; y = r for an agent that finishes; no target where a time-limited episode runs out."""
    al, batch = _learner(tmp_path, AsyncEnvConfig(n_agents=3, info_mode="local", episode_length=25))
    gd = batch.get("agents")
    live = gd.get("valid") & gd.get("active")
    assert not bool(live.all())  # the async schedule leaves steps out
    gd.get("valid")[0, 20:, 1] = False  # agent 1 of episode 0 finishes at step 19
    gd.get("active")[0, 19, 1] = True
    state = al.explore_gen.get_state()
    y, has_target = al.targets(batch)
    al.explore_gen.set_state(state)
    obs, _, live = al._inputs(batch)
    with torch.no_grad():
        logits, idx, onehot = al._sample(al.target, obs)
        q_t = al.target["critic"](obs, onehot, live)[0]["agents"]
    r = al.rewards(gd, "agents")
    e, t, n = live["agents"].shape
    for b in range(e):
        for s in range(t):
            for i in range(n):
                later = [u for u in range(s + 1, t) if live["agents"][b, u, i]]
                if later:
                    u, a = later[0], idx["agents"][b, later[0], i]
                    want = r[b, s, i] + al.a.gamma * q_t[b, u, i, a] - torch.log_softmax(
                        logits["agents"][b, u, i], -1)[a] / al.a.reward_scale
                    assert has_target[b, s, i] and float(y[b, s, i]) == pytest.approx(float(want), rel=1e-4, abs=1e-5)
                elif not gd.get("valid")[b, -1, i]:
                    assert has_target[b, s, i] and float(y[b, s, i]) == pytest.approx(float(r[b, s, i]))
                else:
                    assert not has_target[b, s, i]
    assert bool(has_target[0, 19, 1]) and float(y[0, 19, 1]) == pytest.approx(float(r[0, 19, 1]))
    # the critic's TD loss: the mean over live agent-steps that have a target
    al.explore_gen.set_state(state)
    _, stats = al.critic_loss(batch)
    q = al.online["critic"](obs, {"agents": F.one_hot(gd.get("action"), 5).float()}, live)[0]["agents"]
    q = q.gather(-1, gd.get("action").unsqueeze(-1)).squeeze(-1)
    keep = live["agents"] & has_target
    assert float(stats["loss_q"]) == pytest.approx(float(((q - y)[keep] ** 2).mean()), rel=1e-5)
