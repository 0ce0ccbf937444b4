"""GCS (Ruan et al. 2022): the acyclicity penalty against a matrix exponential, the pruned graph against a
reference topological sort, acting in topological order against a per-world loop, parents-only conditioning,
the PPO log-probs against the per-agent conditionals, the generator's loss by hand; toy learning, smoke runs
(sync and async), exact resume, NaN guard, bad settings."""
import math
from dataclasses import replace

import pytest
import scipy.linalg
import torch
import torch.nn.functional as F

from spacemarl.algorithms.gcs import (GCSActor, GCSConfig, acyclicity, is_acyclic, pair_mask, parent_actions,
                                      prune_to_dag)
from spacemarl.algorithms.random import RandomConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import AsyncEnvConfig, EnvConfig
from spacemarl.errors import ConfigError
from spacemarl.models import build_actor_critic
from spacemarl.training.checkpoint import load_checkpoint
from spacemarl.training.experiment import Experiment
from spacemarl.training.ppo_update import TrainingError
from spacemarl.training.rollout import collect
from spacemarl.training.train import train
from tests.training.test_offpolicy import check_resume_is_exact
from tests.training.test_training import _rows

MODEL = ModelConfig(name="mlp", feature_normalization=True)  # method=gcs's model (Table B.1)
ASYNC = AsyncEnvConfig(n_agents=3, info_mode="global", episode_length=25)


def make_cfg(tmp_path, env=None, algo=None, model=MODEL, **budget):
    b = replace(BUDGETS["smoke"], **{"num_envs": 8, "total_frames": 2 * 8 * 25, "eval_episodes": 4, **budget})
    return validate(RunConfig(env=env or ASYNC, algorithm=GCSConfig(**{"ppo_epochs": 2, **(algo or {})}),
                              model=model, budget=b, run_dir=str(tmp_path),
                              logger=LoggerConfig(backends=["csv"], progress_bar=False)))


# ---------------------------------------------------------------- references written here
def topo_order(adj: torch.Tensor) -> list[int] | None:
    """Kahn's algorithm on adj [N, N] (i -> j): an order, or None when there is a cycle."""
    n = adj.shape[0]
    indeg = [int(adj[:, j].sum()) for j in range(n)]
    todo, order = [j for j in range(n) if indeg[j] == 0], []
    while todo:
        i = todo.pop(0)
        order.append(i)
        for j in range(n):
            if adj[i, j]:
                indeg[j] -= 1
                if indeg[j] == 0:
                    todo.append(j)
    return order if len(order) == n else None


def random_graphs(n, b, p, seed):
    g = torch.Generator().manual_seed(seed)
    sample = (torch.rand(b, n, n, generator=g) < p) & ~torch.eye(n, dtype=torch.bool)
    return sample, torch.rand(b, n, n, generator=g)


# ---------------------------------------------------------------- h(A)
def test_acyclicity_penalty_is_notears_h():
    """h(A) = tr(expm(A o A)) - N against scipy's expm (float64); exactly 0 for a DAG (any weights on a
    permuted strictly triangular matrix), > 0 as soon as one edge closes a cycle."""
    g = torch.Generator().manual_seed(0)
    for n in (2, 3, 5, 10):
        a = torch.rand(4, n, n, generator=g, dtype=torch.float64)
        h = acyclicity(a)
        for k in range(4):
            want = float(scipy.linalg.expm((a[k] * a[k]).numpy()).trace()) - n
            assert float(h[k]) == pytest.approx(want, rel=1e-9)
        perm = torch.randperm(n, generator=g)
        dag = torch.triu(torch.rand(n, n, generator=g), 1)[perm][:, perm]
        assert topo_order(dag > 0) is not None
        assert float(acyclicity(dag)) == 0.0
        cyc = dag.clone()
        i, j = (dag > 0).nonzero()[0].tolist()
        cyc[j, i] = 0.5  # j -> i closes i -> j
        assert float(acyclicity(cyc)) > 1e-3


# ---------------------------------------------------------------- pruning
@pytest.mark.parametrize("n", [2, 3, 5, 10])
def test_is_acyclic_agrees_with_a_topological_sort(n):
    sample, _ = random_graphs(n, 300, 0.25 if n > 3 else 0.6, seed=n)
    got = is_acyclic(sample)
    want = torch.tensor([topo_order(s) is not None for s in sample])
    assert torch.equal(got, want) and 0 < int(want.sum()) < 300  # both kinds of graph occur


def reference_prune(sample: torch.Tensor, score: torch.Tensor) -> torch.Tensor:
    """util.py pruning_1 written out: remove the sampled edges, lowest score first, until acyclic."""
    adj = sample.clone()
    edges = sorted((float(score[i, j]), i, j) for i, j in sample.nonzero().tolist())
    for _, i, j in edges:
        if topo_order(adj) is not None:
            break
        adj[i, j] = False
    return adj


@pytest.mark.parametrize("n", [2, 3, 5, 10])
def test_pruned_graph_is_the_acyclic_result_of_removing_edges_in_score_order(n):
    """For random Bernoulli samples and random scores: acyclic (reference sort), a subgraph of the sample,
    an acyclic sample is kept whole, and the result is the reference edge-by-edge removal's."""
    sample, score = random_graphs(n, 200, 0.5, seed=10 + n)
    dag = prune_to_dag(sample, score)
    for k in range(200):
        assert topo_order(dag[k]) is not None
        assert not bool((dag[k] & ~sample[k]).any())
        assert torch.equal(dag[k], reference_prune(sample[k], score[k])), k
    acyclic = is_acyclic(sample)
    assert torch.equal(dag[acyclic], sample[acyclic])
    assert bool((dag.sum((-1, -2)) < sample.sum((-1, -2)))[~acyclic].all())
    assert prune_to_dag(sample.view(4, 50, n, n), score.view(4, 50, n, n)).shape == (4, 50, n, n)


# ---------------------------------------------------------------- acting in topological order
def make_actor(n=4, obs_dim=7, seed=0, a=None):
    torch.manual_seed(seed)
    backbone, _ = build_actor_critic(ModelConfig(name="mlp"), obs_dim=obs_dim, n_actions=5, n_agents=n)
    actor = GCSActor(backbone, n, 5, obs_dim, a or GCSConfig())
    with torch.no_grad():  # a head that reacts visibly to the parents' block
        actor.head.weight.normal_(0, 1.0)
    return actor.eval()


def random_dags(n, b, seed):
    sample, score = random_graphs(n, b, 0.5, seed)
    return prune_to_dag(sample, score)


def test_an_agent_reads_only_its_parents_actions():
    """Changing a non-parent's action leaves agent j's logits unchanged; changing a parent's changes them."""
    n, b = 5, 64
    actor = make_actor(n)
    feat = torch.randn(b, n, actor.backbone.core.hidden)
    dag = random_dags(n, b, seed=3)
    action = torch.randint(0, 5, (b, n))
    base = actor.logits(feat, dag, action)
    seen_parent = seen_other = 0
    for i in range(n):
        changed = action.clone()
        changed[:, i] = (changed[:, i] + 1) % 5
        moved = ~torch.isclose(actor.logits(feat, dag, changed), base).all(-1)  # [b, N]
        for j in range(n):
            assert torch.equal(moved[:, j], dag[:, i, j]), (i, j)
            seen_parent += int(dag[:, i, j].sum())
            seen_other += int((~dag[:, i, j]).sum())
    assert seen_parent > 50 and seen_other > 50
    blk = parent_actions(dag, action, 5).view(b, n, n, 5)  # slot i of row j: one-hot(a_i) iff i -> j
    assert torch.equal(blk.sum(-1), dag.transpose(-1, -2).float())
    assert torch.equal(blk.argmax(-1)[dag.transpose(-1, -2)], action.unsqueeze(1).expand(b, n, n)[dag.transpose(-1, -2)])


@pytest.mark.parametrize("greedy", [True, False])
def test_agents_act_in_topological_order(greedy):
    """act_in_order equals a per-world loop over a reference topological order, each agent choosing
    after its parents with their chosen actions (same Gumbel draws when sampling); its log-probs are
    each agent's conditional log pi(a_j | o_j, a_parents)."""
    n, b = 6, 40
    actor = make_actor(n)
    feat = torch.randn(b, n, actor.backbone.core.hidden)
    dag = random_dags(n, b, seed=5)
    assert int(dag.sum()) > b  # graphs with depth
    gen = torch.Generator().manual_seed(9)
    action, logp = actor.act_in_order(feat, dag, greedy, None if greedy else gen)
    gumbel = None
    if not greedy:
        u = torch.rand(b, n, 5, generator=torch.Generator().manual_seed(9))
        gumbel = -(-(u.clamp_min(1e-20)).log()).log()
    for w in range(b):
        order = topo_order(dag[w])
        chosen = torch.full((n,), -1)
        for j in order:
            parents = dag[w, :, j].nonzero().flatten().tolist()
            assert all(int(chosen[p]) >= 0 for p in parents)  # the parents have acted
            block = torch.zeros(n, 5)
            for p in parents:
                block[p, chosen[p]] = 1.0
            lp = torch.log_softmax(actor.head(torch.cat([feat[w, j], block.flatten()])), -1)
            chosen[j] = int(lp.argmax()) if greedy else int((lp + gumbel[w, j]).argmax())
            assert float(logp[w, j]) == pytest.approx(float(lp[chosen[j]]), abs=1e-5)
        assert torch.equal(action[w], chosen)


def _collected(tmp_path, env=ASYNC, **algo):
    ex = Experiment(make_cfg(tmp_path, env, algo))
    al = ex.algorithm
    return al, collect(ex.env, al.collection_policy(), 1, al.stored_keys)


def test_recorded_graphs_and_the_ppo_log_probs(tmp_path):
    """Async env: the recorded graph is a DAG inside the sample, between live agents only (an agent that
    does not act is no parent and no child); the update's per-agent log-probs (actor.sequence on the stored
    DAG and actions) equal the conditionals recorded while acting, so the joint log-prob in the PPO ratio is
    their sum and the first epoch's ratios are 1."""
    al, data = _collected(tmp_path)
    gd = data.get("agents")
    live = gd.get("valid") & gd.get("active")
    assert not bool(live.all()) and bool(live.any())
    dag, sample = gd.get("graph"), gd.get("graph_sample")
    assert int(dag.sum()) > 0 and int((sample & ~dag).sum()) > 0  # edges are kept and pruned
    assert not bool((dag & ~sample).any()) and not bool((sample & ~pair_mask(live)).any())
    assert bool(is_acyclic(dag).all())
    actor = al.actors["agents"]
    with torch.no_grad():
        logits, _ = actor.sequence(gd.select(*al.actor_keys), gd.get("actor_h")[:, 0], data.get("is_init"))
    lp = torch.log_softmax(logits, -1).gather(-1, gd.get("action").unsqueeze(-1)).squeeze(-1)
    assert torch.allclose(lp[live], gd.get("sample_log_prob")[live], atol=1e-5)
    joint = (lp * live).sum(-1)
    assert torch.allclose(joint, (gd.get("sample_log_prob") * live).sum(-1), atol=1e-5)
    # an agent's last action (the generator's input) is its action at its latest decision, none at the start
    last = gd.get("last_action")
    assert bool((last[:, 0] == -1).all())
    for t in range(1, last.shape[1]):
        prev = torch.where(live[:, t - 1], gd.get("action")[:, t - 1], last[:, t - 1])
        assert torch.equal(last[:, t], prev)


def test_generator_loss_by_hand(tmp_path):
    """-mean_t[sum_{i!=j live} log Bernoulli(G_ij; p_ij) * sum_i A_i] + mean_t h(P o live pairs), step by step."""
    al, data = _collected(tmp_path)
    al._values_and_targets(data, "agents")
    al.actors.eval()  # no dropout: a deterministic generator
    gd = data.get("agents")
    out = al.graph_loss(gd, "agents")
    actor = al.actors["agents"]
    live = gd.get("valid") & gd.get("active")
    pg, h, count = 0.0, 0.0, 0
    with torch.no_grad():
        for w in range(gd.shape[0]):
            for t in range(gd.shape[1]):
                if not bool(live[w, t].any()):
                    continue
                x = actor.generator_input(gd.get("observation")[w, t], gd.get("last_action")[w, t])
                p = torch.sigmoid(actor.generator(x, gd.get("valid")[w, t]))
                ll, m = 0.0, torch.zeros_like(p)
                for i in range(3):
                    for j in range(3):
                        if i != j and live[w, t, i] and live[w, t, j]:
                            s = bool(gd.get("graph_sample")[w, t, i, j])
                            ll += math.log(float(p[i, j]) if s else 1 - float(p[i, j]))
                            m[i, j] = p[i, j]
                pg -= ll * float((gd.get("advantage")[w, t] * live[w, t]).sum())
                h += float(scipy.linalg.expm((m * m).double().numpy()).trace()) - 3
                count += 1
    assert float(out["loss_graph_pg"]) == pytest.approx(pg / count, rel=1e-4, abs=1e-6)
    assert float(out["acyclicity"]) == pytest.approx(h / count, rel=1e-4, abs=1e-7)


def test_generator_reads_valid_agents_only():
    """A finished (not valid) agent's observation moves no other agent's edge probabilities."""
    n = 4
    actor = make_actor(n)
    x = torch.randn(8, n, 7 + n + 5)
    valid = torch.ones(8, n, dtype=torch.bool)
    valid[:, 2] = False
    z = actor.generator(x, valid)
    x2 = x.clone()
    x2[:, 2] += 3.0
    z2 = actor.generator(x2, valid)
    keep = [0, 1, 3]
    assert torch.allclose(z[:, keep][:, :, keep], z2[:, keep][:, :, keep], atol=1e-6)
    assert not torch.allclose(actor.generator(x2, torch.ones_like(valid)), actor.generator(x, torch.ones_like(valid)))


# ---------------------------------------------------------------- runs
@pytest.mark.slow
def test_gcs_learns_the_toy(tmp_path):
    """The learners' one-agent ground toy (no pairs: GCS reduces to its MAPPO actor), 4 PPO epochs, two
    episodes per iteration, 32 worlds, 40k frames. Measured greedy success (seed 0, 100 episodes): 0.07 at
    6.4k frames, 0.14 at 12.8k, 0.54 at 19.2k, 0.67 at 25.6k, 0.79 at 32k, 0.99 at 38.4k, 1.00 at 40k;
    ~11 s on one core. Random: below 0.3."""
    cfg = make_cfg(tmp_path, EnvConfig(info_mode="local", dynamics="ground", n_agents=1, n_obstacles=0,
                                       goal_radius_km=0.15),
                   {"ppo_epochs": 4, "episodes_per_iteration": 2}, model=ModelConfig(name="mlp"), num_envs=32,
                   total_frames=40_000, eval_every=1000, checkpoint_every=1000, eval_episodes=100)
    ev = train(cfg)["final_eval"]
    rnd = train(replace(cfg, algorithm=RandomConfig(), run_dir=str(tmp_path / "r")))
    assert rnd["final_eval"]["success_rate"] < 0.3
    assert ev["success_rate"] >= 0.8, ev


@pytest.mark.parametrize("env", [EnvConfig(n_agents=3, info_mode="global"), ASYNC], ids=["satellite", "async"])
def test_smoke(tmp_path, env):
    ev = train(make_cfg(tmp_path, env))["final_eval"]
    assert 0.0 <= ev["success_rate"] <= 1.0
    row = _rows(tmp_path / "metrics.csv")[-1]
    for k in ("loss_actor", "loss_value", "loss_graph", "loss_graph_pg", "acyclicity"):
        assert math.isfinite(float(row[f"loss/{k}"])), k
    assert float(row["loss/acyclicity"]) >= 0.0
    assert 0.0 < float(row["loss/dag_edge_fraction"]) < 1.0
    pairs = float(row["loss/generator_pair_fraction"])
    if isinstance(env, AsyncEnvConfig):  # finished agents leave the generator's graph
        assert 0.0 < pairs <= 1.0
    else:
        assert pairs == 1.0
    assert set(load_checkpoint(tmp_path)["algorithm"]["rng"]) == {"sample", "minibatch", "dropout"}
    from spacemarl.evaluate import main as evaluate_main  # the saved greedy policy (policy_from_state)
    again = evaluate_main([f"checkpoint={tmp_path}", "episodes=4"])
    assert again["reward"] == pytest.approx(ev["reward"], rel=1e-6)


def test_resume_continues_exactly(tmp_path):
    """Networks (generator included), optimiser, normaliser and the three generators bit-identical after a
    resume, and identical log rows."""
    full = make_cfg(tmp_path / "full", total_frames=4 * 8 * 25, eval_every=2, checkpoint_every=2)
    check_resume_is_exact(tmp_path, full, 2 * 8 * 25, min_updates=None)


def test_nan_loss_is_a_clear_error(tmp_path):
    cfg = make_cfg(tmp_path, EnvConfig(n_agents=3, info_mode="global", goal_bonus=math.inf, goal_radius_km=5.0))
    with pytest.raises(TrainingError, match="non-finite"):
        train(cfg)


def test_bad_settings_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="prune='topo'.*random, probability"):
        make_cfg(tmp_path, algo={"prune": "topo"})
    with pytest.raises(ConfigError, match="needs model=mlp"):
        make_cfg(tmp_path, EnvConfig(info_mode="graph"), model=ModelConfig(name="graph"))
    with pytest.raises(ConfigError, match="gat_layers=0"):
        make_cfg(tmp_path, algo={"gat_layers": 0})
    with pytest.raises(ConfigError, match="gat_dropout=1.0"):
        make_cfg(tmp_path, algo={"gat_dropout": 1.0})


def test_method_gcs_composes():
    """method=gcs: algorithm gcs on asyncMAPPO's model settings (MLP, feature normalisation, global obs)."""
    from hydra import compose, initialize_config_dir

    from spacemarl.run import CONF_DIR
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        c = compose(config_name="config", overrides=["+method=gcs", "env=async_satellite"])
    assert c.algorithm.name == "gcs" and c.model.name == "mlp" and c.model.feature_normalization
    assert c.env.info_mode == "global"
    assert (c.algorithm.gat_heads, c.algorithm.gat_layers, c.algorithm.decoder_hidden) == (4, 4, 64)


def test_parallel_actor_critic_is_the_same_update_bit_for_bit(tmp_path):
    """GCS's actor side carries the generator's loss and its dropout draws: on two threads the update is the
    one-thread update, bit for bit (parameters and statistics)."""
    (one, data), (two, _) = (_collected(tmp_path / str(p), parallel_actor_critic=p) for p in (False, True))
    s_one, s_two = one.update(data.clone()), two.update(data.clone())
    assert s_one == s_two
    for p, q in zip([*one.actors.parameters(), *one.critics.parameters()],
                    [*two.actors.parameters(), *two.critics.parameters()]):
        assert torch.equal(p, q)
