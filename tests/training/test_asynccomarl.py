"""AsyncCoMARL (SPEC 7): individual actors, the critic's inputs, the "MARL" encoder, decision masks, runs."""
from dataclasses import replace

import pytest
import torch

from spacemarl.algorithms.mappo import MAPPOConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import AsyncEnvConfig
from spacemarl.envs.registry import build_env
from spacemarl.errors import ConfigError
from spacemarl.models import GraphEncoder, build_actor_critic
from spacemarl.models.actor_critic import GraphActor, GraphCritic
from spacemarl.models.mean_encoder import MeanNeighbourEncoder
from spacemarl.training.checkpoint import load_checkpoint
from spacemarl.training.experiment import Experiment
from spacemarl.training.rollout import collect
from spacemarl.training.train import train
from tests.training.test_training import _rows, assert_same_state

ASYNC_MODEL = ModelConfig(name="graph", actor_sharing="individual", critic_own_observation=True)


def async_batch(n_agents=3, b=4, steps=12, seed=0, **env):
    """Observations [b, steps, N] of the async env under random actions (some agents inactive)."""
    e = build_env(AsyncEnvConfig(n_agents=n_agents, mu_max=3, **env), num_envs=b, seed=seed)
    g = torch.Generator().manual_seed(seed)
    td, out = e.reset(), []
    for _ in range(steps):
        out.append(td.get("agents").exclude("reward").clone())
        td.set(("agents", "action"), torch.randint(0, 5, (b, n_agents), generator=g))
        td = e.step(td).get("next")
    return torch.stack(out, 1)


def test_individual_actors_are_one_network_per_agent():
    torch.manual_seed(0)
    agents = async_batch()
    actor = GraphActor(GraphEncoder(), per_agent=3)
    h0 = actor.initial_state(4, 3)
    init = torch.zeros(4, 12, dtype=torch.bool)
    init[:, 0] = True
    out, _ = actor.sequence(agents, h0, init)
    for k in range(3):  # agent k's outputs: a shared actor that holds network k
        shared = GraphActor(actor.encoder)
        shared.core.load_state_dict(actor.core.nets[k].state_dict())
        ref, _ = shared.sequence(agents, h0, init)
        assert torch.allclose(out[..., k, :], ref[..., k, :], atol=1e-6)
        step, _ = actor.step(agents[:, 0], h0, init[:, 0])
        assert torch.allclose(step[:, k], ref[:, 0, k], atol=1e-6)
    assert not torch.allclose(out[..., 0, :], out[..., 1, :])
    out[..., 0, :].sum().backward()  # agent 0's outputs train network 0 only
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.core.nets[0].parameters()
               if p.requires_grad and p is not actor.core.nets[0].gru.bias_hh)
    assert all(p.grad is None or p.grad.abs().sum() == 0 for k in (1, 2) for p in actor.core.nets[k].parameters())


def test_critic_reads_the_pool_its_own_observation_and_optionally_its_action():
    torch.manual_seed(0)
    agents = async_batch()[:, 3]
    base = GraphCritic(GraphEncoder())
    critic = GraphCritic(GraphEncoder(), own_observation=True, action_dim=5)
    critic.encoder.load_state_dict(base.encoder.state_dict())
    pool = base.features(agents)  # [B, N, H], the same for every agent
    with pytest.raises(KeyError, match="action"):
        critic.features(agents)
    agents.set("action", torch.randint(0, 5, agents.batch_size))
    x = critic.features(agents)
    h = pool.shape[-1]
    assert torch.equal(x[..., :h], pool)
    assert torch.equal(x[..., h:h + 6], agents["observation"])
    assert torch.equal(x[..., h + 6:].argmax(-1), agents["action"]) and bool((x[..., h + 6:].sum(-1) == 1).all())
    assert not critic.agent_invariant and base.agent_invariant


def test_mean_encoder_by_hand():
    torch.manual_seed(1)
    agents = async_batch(n_agents=3)[:, 2]
    enc = MeanNeighbourEncoder(hidden=8)
    out = enc(*(agents[k] for k in ("node_features", "node_type", "edge_mask", "edge_dist")))
    nf, nt, em = agents["node_features"], agents["node_type"], agents["edge_mask"]
    for b in range(nf.shape[0]):
        for i in range(3):
            x = [torch.cat([nf[b, i, j], torch.nn.functional.one_hot(nt[b, i, j], 4).float()]) for j in range(nf.shape[2])]
            nbrs = [x[j] for j in range(len(x)) if em[b, i, j]]
            mean = torch.stack(nbrs).mean(0) if nbrs else torch.zeros_like(x[0])
            assert torch.allclose(out[b, i], enc.mlp(torch.cat([x[i], mean])), atol=1e-6)


def test_synchronous_learner_ignores_the_masks():
    agents = async_batch(steps=10)
    active = agents["active"] & agents["valid"]
    assert not bool(active.all())  # some agents wait: the masks matter
    torch.manual_seed(0)
    actor, _ = build_actor_critic(ModelConfig(), obs_dim=6, n_agents=3)
    h0, init = actor.initial_state(4, 3), torch.zeros(4, 10, dtype=torch.bool)
    masked, _ = actor.sequence(agents, h0, init)
    blind = agents.exclude("active", "valid")
    actor.uses_masks = False
    ignoring, _ = actor.sequence(agents, h0, init)
    plain, _ = actor.sequence(blind, h0, init)
    assert torch.equal(ignoring, plain) and not torch.allclose(masked, plain)


def run_cfg(tmp_path, method="asynccomarl", model=ASYNC_MODEL, **budget):
    b = replace(BUDGETS["smoke"], **{"num_envs": 8, "total_frames": 2 * 8 * 40, "eval_episodes": 4, **budget})
    return validate(RunConfig(env=AsyncEnvConfig(episode_length=20), algorithm=MAPPOConfig(name=method, ppo_epochs=1),
                              model=model, budget=b, run_dir=str(tmp_path),
                              logger=LoggerConfig(backends=["csv"], progress_bar=False)))


def test_learner_trains_on_decisions_and_spacemarl_on_every_step(tmp_path):
    for method, model, want in (("asynccomarl", ASYNC_MODEL, True), ("spacemarl", ModelConfig(), False)):
        ex = Experiment(run_cfg(tmp_path / method, method, model))
        al = ex.algorithm
        assert al.decision_masks is want
        data = collect(ex.env, al.collection_policy(), 1, al.stored_keys)
        gd = data.get("agents")
        live = al.live(gd)
        assert torch.equal(live, gd["valid"] & gd["active"]) if want else bool(live.all())
        assert not bool((gd["valid"] & gd["active"]).all())
        al.update(data)


def test_between_decisions_accumulate_carries_rewards(tmp_path):
    cfg = run_cfg(tmp_path)
    acc = replace(cfg, env=replace(cfg.env, between_decisions="accumulate"))
    assert not Experiment(cfg).algorithm.carry_rewards
    assert Experiment(acc).algorithm.carry_rewards


def test_resume_continues_exactly(tmp_path):
    full = run_cfg(tmp_path / "full", total_frames=4 * 8 * 40, eval_every=2, checkpoint_every=2)
    train(full)
    part = replace(full, run_dir=str(tmp_path / "part"), budget=replace(full.budget, total_frames=2 * 8 * 40))
    train(part)
    train(replace(part, resume=True, budget=full.budget))
    a, b = load_checkpoint(tmp_path / "full"), load_checkpoint(tmp_path / "part")
    assert_same_state(a["algorithm"], b["algorithm"])
    assert _rows(tmp_path / "full" / "metrics.csv") == _rows(tmp_path / "part" / "metrics.csv")


@pytest.mark.parametrize("model, match", [
    (ModelConfig(name="mlp", critic_own_observation=True), "critic_own_observation"),
    (ModelConfig(graph_encoder="gat"), "graph_encoder"),
    (ModelConfig(actor_sharing="per_team"), "actor_sharing"),
])
def test_bad_model_settings(tmp_path, model, match):
    with pytest.raises(ConfigError, match=match):
        run_cfg(tmp_path, "mappo" if model.name == "mlp" else "asynccomarl", model)


def test_individual_actors_need_the_training_team_size(tmp_path):
    cfg = run_cfg(tmp_path)
    with pytest.raises(ConfigError, match="eval_n_agents"):
        validate(replace(cfg, eval_n_agents=[5]))


ASYNC_MAPPO_MODEL = ModelConfig(name="mlp", feature_normalization=True)  # conf/method/asyncmappo.yaml


@pytest.mark.parametrize("method, model, info", [("asynccomarl", ASYNC_MODEL, "graph"),
                                                 ("asyncmappo", ASYNC_MAPPO_MODEL, "global")])
def test_tiny_async_problem_is_learned(tmp_path, method, model, info):
    """One agent acting every 1-3 steps (ground dynamics, no obstacles, 150 m goal radius, 25 steps):
    learning from its own decisions gets there; random stays below 0.3."""
    from spacemarl.algorithms.random import RandomConfig
    env = AsyncEnvConfig(dynamics="ground", n_agents=1, n_obstacles=0, goal_radius_km=0.15, episode_length=25,
                         mu_max=3, info_mode=info)
    b = replace(BUDGETS["smoke"], num_envs=32, total_frames=32 * 50 * 25, eval_every=1000, checkpoint_every=1000,
                eval_episodes=100)
    cfg = validate(RunConfig(env=env, algorithm=MAPPOConfig(name=method, ppo_epochs=4), model=model,
                             budget=b, run_dir=str(tmp_path), logger=LoggerConfig(backends=["csv"], progress_bar=False)))
    ev = train(cfg)["final_eval"]
    rnd = train(replace(cfg, algorithm=RandomConfig(), run_dir=str(tmp_path / "r")))
    assert rnd["final_eval"]["success_rate"] < 0.3
    assert ev["success_rate"] >= 0.8, ev


def test_feature_normalization_is_layernorm_of_the_mlp_inputs():
    """LayerNorm is invariant to scaling an agent's whole input: with it the actor's output does not change
    when the observation is scaled, without it it does."""
    torch.manual_seed(0)
    obs = torch.randn(4, 3, 8)
    h0, init = torch.zeros(4, 3, 64), torch.zeros(4, dtype=torch.bool)
    for norm in (True, False):
        actor, critic = build_actor_critic(ModelConfig(name="mlp", feature_normalization=norm), obs_dim=8, n_agents=3)
        a, _ = actor.step({"observation": obs}, h0, init)
        b, _ = actor.step({"observation": 3.0 * obs}, h0, init)
        v, _ = critic.step({"observation": obs}, h0, init)
        w, _ = critic.step({"observation": 3.0 * obs}, h0, init)
        assert torch.allclose(a, b, atol=1e-5) == norm and torch.allclose(v, w, atol=1e-5) == norm


@pytest.mark.parametrize("method, model, match", [
    ("asyncmappo", ModelConfig(name="graph"), "asyncmappo needs model=mlp"),
    ("asynccomarl", ModelConfig(name="graph", feature_normalization=True), "feature_normalization"),
])
def test_bad_async_method_settings(tmp_path, method, model, match):
    with pytest.raises(ConfigError, match=match):
        run_cfg(tmp_path, method, model)


def test_one_network_for_rovers_and_towers_on_the_pair_graph(tmp_path):
    """AsyncCoMARL on Rover-Tower (thesis 714): one shared actor over both classes' block observations,
    its encoder as wide as the env's node features; it collects, updates and is rebuilt from a checkpoint."""
    from spacemarl.envs import RoverTowerConfig
    from spacemarl.algorithms.mappo import MAPPO
    cfg = run_cfg(tmp_path, model=ModelConfig(name="graph", critic_own_observation=True))
    cfg = validate(replace(cfg, env=RoverTowerConfig(mode="async", groups="single", info_mode="graph",
                                                     episode_length=20)))
    ex = Experiment(cfg)
    al = ex.algorithm
    width = ex.env.observation_spec["agents", "node_features"].shape[-1]
    assert width == 2 + (4 + 5 + 4) + (4 + 4)
    assert al.actors["agents"].encoder.node_features == width == al.critics["agents"].encoder.node_features
    data = collect(ex.env, al.collection_policy(), 1, al.stored_keys)
    assert torch.isfinite(torch.tensor(list(al.update(data).values()))).all()
    policy = MAPPO.policy_from_state(al.state_dict(), ex.env)
    assert policy is not None
