"""Off-policy learners (VDN, QMIX, DGN) and their shared machinery: learning on the toy, resume,
NaN guard, and the pieces checked against hand computations (epsilon schedule, targets, mixers,
masked attention, replay)."""
import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from spacemarl.algorithms import algorithm_entry
from spacemarl.algorithms.random import RandomConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import EnvConfig
from spacemarl.errors import ConfigError
from spacemarl.training.checkpoint import load_checkpoint
from spacemarl.training.offpolicy import OffPolicyConfig, epsilon_at
from spacemarl.training.replay import EpisodeReplay
from spacemarl.training.train import train
from tests.training.test_training import _rows, assert_same_state

LEARNERS = ["vdn", "qmix", "dgn"]


def model_for(name: str) -> ModelConfig:
    """DGN: pytorch_DGN's feed-forward network (hidden 128, no GRU); the others: the GRU-64 MLP."""
    return ModelConfig(name="mlp", recurrent=False, hidden=128) if name == "dgn" else ModelConfig(name="mlp")


def make_cfg(tmp_path, name, info_mode=None, env=None, **budget):
    info_mode = info_mode or ("graph" if name == "dgn" else "local")
    b = replace(BUDGETS["smoke"], **{"num_envs": 8, "total_frames": 2 * 8 * 50, "eval_episodes": 4, **budget})
    _, config_cls = algorithm_entry(name)
    algo = RandomConfig() if name == "random" else config_cls(name=name, warmup_episodes=4, batch_episodes=4,
                                                              buffer_episodes=64, epsilon_anneal_frames=2000)
    return validate(RunConfig(env=env or EnvConfig(info_mode=info_mode), algorithm=algo, model=model_for(name),
                              budget=b, run_dir=str(tmp_path), logger=LoggerConfig(backends=["csv"], progress_bar=False)))


TOY = dict(dynamics="ground", n_agents=1, n_obstacles=0, goal_radius_km=0.15)


@pytest.mark.slow
@pytest.mark.parametrize("name,frames", [("vdn", 40_000), ("qmix", 40_000), ("dgn", 60_000)])
def test_learner_learns_the_toy(tmp_path, name, frames):
    """One agent, ground dynamics, 150 m goal radius (the MAPPO learner test's toy), Table A.2 settings
    except a 10k-step epsilon anneal and no input LayerNorm (``feature_normalization``: on this 6-value
    observation it removes the distance scale, see the next test). Measured greedy success (seed 0):
    vdn 1.00 and qmix 1.00 at 40k frames, dgn 0.99 at 60k; with the LayerNorm, at 60k frames: vdn 0.77,
    qmix 1.00, dgn 0.48. Random stays below 0.3."""
    info = "graph" if name == "dgn" else "local"
    algo = algorithm_entry(name)[1](name=name, epsilon_anneal_frames=10_000, feature_normalization=False)
    cfg = validate(RunConfig(env=EnvConfig(info_mode=info, **TOY), algorithm=algo, model=model_for(name),
                             run_dir=str(tmp_path),
                             budget=replace(BUDGETS["smoke"], num_envs=32, total_frames=frames, eval_episodes=100,
                                            eval_every=1000, checkpoint_every=1000),
                             logger=LoggerConfig(backends=[], progress_bar=False)))
    ev = train(cfg)["final_eval"]
    rnd = train(replace(cfg, algorithm=RandomConfig(), model=ModelConfig(name="mlp"), run_dir=str(tmp_path / "r")))
    assert rnd["final_eval"]["success_rate"] < 0.3
    assert ev["success_rate"] >= 0.8, ev


def test_feature_normalization_discards_the_observation_scale():
    """marlbenchmark's feature normalisation is a LayerNorm over the input features: the network
    cannot tell an observation from the same observation scaled (near the goal from far away)."""
    from spacemarl.training.offpolicy import FeatureNormMLP
    torch.manual_seed(0)
    obs = torch.randn(4, 3, 6)
    normed = FeatureNormMLP(6, 5, feature_norm=True)
    plain = FeatureNormMLP(6, 5, feature_norm=False)
    for net, invariant in ((normed, True), (plain, False)):
        h = net.initial_state(4, 3)
        init = torch.ones(4, dtype=torch.bool)
        a, _ = net.step({"observation": obs}, h, init)
        b, _ = net.step({"observation": 10 * obs}, h, init)
        assert torch.allclose(a, b, atol=1e-5) == invariant


@pytest.mark.parametrize("name", LEARNERS)
def test_smoke_three_agents(tmp_path, name):
    info = "graph" if name == "dgn" else "global"
    summary = train(make_cfg(tmp_path, name, info_mode=info))
    assert 0.0 <= summary["final_eval"]["success_rate"] <= 1.0
    assert (tmp_path / "checkpoint.pt").exists()
    rows = _rows(tmp_path / "metrics.csv")
    assert "loss/loss_td" in rows[-1] and math.isfinite(float(rows[-1]["loss/loss_td"]))


def check_resume_is_exact(tmp_path, full, half_frames: int, min_updates: int | None = 0) -> None:
    """Train ``full`` (4 iterations), and separately its first half then a resume: the checkpoints'
    algorithm state (networks, targets, optimisers, replay buffer, generators) and the log rows agree bitwise.
    ``min_updates``: the off-policy learners' gradient-step count must exceed it (None: no such counter)."""
    train(full)
    part = replace(full, run_dir=str(tmp_path / "part"), budget=replace(full.budget, total_frames=half_frames))
    train(part)
    train(replace(part, resume=True, budget=full.budget))
    a, b = load_checkpoint(full.run_dir), load_checkpoint(tmp_path / "part")
    assert a["counters"]["iteration"] == b["counters"]["iteration"] == 4
    if min_updates is not None:
        assert a["algorithm"]["counters"]["updates"] > min_updates
    assert_same_state(a["algorithm"], b["algorithm"])
    assert _rows(Path(full.run_dir) / "metrics.csv") == _rows(tmp_path / "part" / "metrics.csv")


@pytest.mark.parametrize("name", LEARNERS)
def test_resume_continues_exactly(tmp_path, name):
    """Networks, targets, optimiser, replay buffer and generators bit-identical after a resume."""
    full = make_cfg(tmp_path / "full", name, total_frames=4 * 8 * 25, eval_every=2, checkpoint_every=2)
    check_resume_is_exact(tmp_path, full, 2 * 8 * 25)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_resume_continues_exactly_on_cuda(tmp_path):
    """On the GPU, epsilon-greedy and the warm-up draw from the default CUDA generator: the checkpoint restores it."""
    full = replace(make_cfg(tmp_path / "full", "vdn", total_frames=4 * 8 * 25, eval_every=2, checkpoint_every=2),
                   device="cuda")
    check_resume_is_exact(tmp_path, full, 2 * 8 * 25)


@pytest.mark.parametrize("name", LEARNERS)
def test_nan_loss_is_a_clear_error(tmp_path, name):
    cfg = make_cfg(tmp_path, name)
    check_nan_loss_is_a_clear_error(replace(cfg, algorithm=replace(cfg.algorithm, reward_normalization=False)))


def check_nan_loss_is_a_clear_error(cfg, match: str = "non-finite") -> None:
    """An infinite goal bonus makes the loss non-finite: training stops with a TrainingError naming it."""
    from spacemarl.training.ppo_update import TrainingError
    with pytest.raises(TrainingError, match=match):
        train(replace(cfg, env=replace(cfg.env, goal_bonus=math.inf, goal_radius_km=5.0)))


def test_epsilon_schedule_is_linear_in_env_steps():
    a = OffPolicyConfig(epsilon_start=1.0, epsilon_end=0.05, epsilon_anneal_frames=50_000)
    assert epsilon_at(a, 0) == 1.0
    assert epsilon_at(a, 25_000) == pytest.approx(0.525)
    assert epsilon_at(a, 50_000) == pytest.approx(0.05) and epsilon_at(a, 10**7) == pytest.approx(0.05)


def test_bad_settings_are_clear_errors(tmp_path):
    base = make_cfg(tmp_path, "vdn")
    with pytest.raises(ConfigError, match="target_update='sometimes'"):
        validate(replace(base, algorithm=replace(base.algorithm, target_update="sometimes")))
    with pytest.raises(ConfigError, match="info_mode=graph"):
        make_cfg(tmp_path, "dgn", info_mode="local")
    with pytest.raises(ConfigError, match="recurrent"):
        validate(replace(make_cfg(tmp_path, "dgn"), model=ModelConfig(name="mlp", hidden=128)))
    with pytest.raises(ConfigError, match="model=mlp"):
        validate(replace(base, model=ModelConfig(name="graph")))
    with pytest.raises(ConfigError, match="train_interval_episodes"):
        validate(replace(base, algorithm=replace(base.algorithm, train_interval_episodes=3)))


def test_vdn_target_is_team_reward_plus_discounted_next_sum(tmp_path):
    """VDN with hand-set Q-networks: the TD target equals the formula computed by hand."""
    from spacemarl.training.experiment import Experiment
    cfg = make_cfg(tmp_path, "vdn", env=EnvConfig(info_mode="local", n_agents=2, n_obstacles=0))
    cfg = replace(cfg, algorithm=replace(cfg.algorithm, reward_normalization=False, double_q=False))
    algo = Experiment(cfg).algorithm
    e, t, n, a = 2, 3, 2, 5
    q_vals = torch.arange(e * t * n * a, dtype=torch.float32).reshape(e, t, n, a) / 10

    class Fixed(torch.nn.Module):
        def __init__(self, q):
            super().__init__()
            self.q, self.w = q, torch.nn.Parameter(torch.ones(()))

        def initial_state(self, b, n, device=None):
            return torch.zeros(b, n, 1)

        def sequence(self, agents, h0, is_init):
            return self.q * self.w, h0
    algo.online["q"]["agents"] = Fixed(q_vals)
    algo.target["q"]["agents"] = Fixed(q_vals * 2)
    algo.optimizer = torch.optim.SGD(algo.online.parameters(), lr=0.0)
    action = torch.randint(0, a, (e, t, n))
    reward = torch.randn(e, t, n, 1)
    done = torch.zeros(e, t, dtype=torch.bool)
    done[:, -1] = True
    batch = TensorDict({"agents": TensorDict({"observation": torch.zeros(e, t, n, 6), "action": action, "reward": reward,
                                              "valid": torch.ones(e, t, n, dtype=torch.bool),
                                              "active": torch.ones(e, t, n, dtype=torch.bool)}, [e, t, n]),
                        "is_init": torch.zeros(e, t, dtype=torch.bool), "done": done,
                        "terminated": torch.zeros(e, t, dtype=torch.bool)}, [e, t])
    out = algo.train_step(batch)
    q_tot = q_vals.gather(-1, action.unsqueeze(-1)).squeeze(-1).sum(-1)
    nxt = (q_vals * 2).max(-1).values.sum(-1)
    y = reward.squeeze(-1).sum(-1)[:, :-1] + algo.a.gamma * nxt[:, 1:]  # the truncated last step has no target
    assert float(out["loss_td"]) == pytest.approx(float(((q_tot[:, :-1] - y) ** 2).mean()), rel=1e-5)


def test_qmix_mixer_is_monotonic_in_every_agent_value():
    from spacemarl.algorithms.value_decomposition import HyperQMixer
    torch.manual_seed(0)
    mixer = HyperQMixer(state_dim=7, n_agents=3, embed=32, hyper_hidden=64)
    q = torch.randn(50, 3, 1, requires_grad=True)
    state = torch.randn(50, 7)
    mixer(q, state).sum().backward()
    assert (q.grad >= 0).all() and (q.grad > 0).any()


def test_dgn_attention_stays_in_the_neighbourhood():
    """An agent's Q-values do not change when an agent outside its neighbourhood changes its observation."""
    from spacemarl.algorithms.dgn import DGNNet
    torch.manual_seed(0)
    net = DGNNet(obs_dim=6, n_actions=5, hidden=16, heads=4, layers=2, feature_norm=True)
    obs = torch.randn(1, 3, 6)
    edge = torch.zeros(1, 3, 9, dtype=torch.bool)
    edge[0, 0, 1] = edge[0, 1, 0] = True  # agents 0 and 1 see each other; agent 2 is alone
    q, atts = net.q_and_attention({"observation": obs, "edge_mask": edge})
    obs2 = obs.clone()
    obs2[0, 2] += torch.randn(6)
    q2, _ = net.q_and_attention({"observation": obs2, "edge_mask": edge})
    assert torch.allclose(q[0, :2], q2[0, :2]) and not torch.allclose(q[0, 2], q2[0, 2])
    att = atts[0][0]  # [heads, N, N]
    assert torch.allclose(att.sum(-1), torch.ones(4, 3))
    assert float(att[:, 0, 2].max()) < 1e-6 and float(att[:, 2, 2].min()) == pytest.approx(1.0)


def test_replay_keeps_the_newest_episodes_and_reward_moments():
    rb = EpisodeReplay(capacity=3, batch_episodes=2, seed=0)

    def episodes(values):
        r = torch.tensor(values, dtype=torch.float32).view(-1, 1, 1, 1).expand(-1, 2, 1, 1)
        return TensorDict({"agents": TensorDict({"reward": r.clone(), "valid": torch.ones(len(values), 2, 1,
                                                                                          dtype=torch.bool)},
                                                [len(values), 2, 1])}, [len(values), 2])
    rb.extend(episodes([1.0, 2.0]), ["agents"])
    rb.extend(episodes([3.0, 4.0]), ["agents"])
    held = sorted(float(x) for x in rb.buffer[:]["agents", "reward"][:, 0, 0, 0])
    assert held == [2.0, 3.0, 4.0] and len(rb) == 3
    mean, std = rb.reward_moments("agents")
    assert float(mean) == pytest.approx(3.0) and float(std) == pytest.approx(torch.tensor([2., 2, 3, 3, 4, 4]).std().item())
    assert rb.sample().batch_size == torch.Size([2, 2])


def test_replay_checkpoint_holds_the_filled_episodes_only():
    """A part-filled buffer's saved state is the size of its episodes, not of the preallocated storage
    (a view's torch.save writes its whole storage: 1.15 GB for TransfQMix's 192 of 5000 episodes), and it
    restores the same episodes."""
    import io
    obs = torch.randn(10, 25, 3, 64)
    rb = EpisodeReplay(capacity=1000, batch_episodes=2, seed=0)
    rb.extend(TensorDict({"agents": TensorDict({"observation": obs}, [10, 25, 3])}, [10, 25]), [], None)
    buf = io.BytesIO()
    torch.save(rb.state_dict(), buf)
    filled = obs.numel() * obs.element_size()
    assert filled < buf.tell() < 1.1 * filled  # the full storage would be 100x
    again = EpisodeReplay(capacity=1000, batch_episodes=2, seed=0)
    buf.seek(0)
    again.load_state_dict(torch.load(buf, weights_only=False))
    assert len(again) == 10 and torch.equal(again.buffer[:]["agents", "observation"], obs)
