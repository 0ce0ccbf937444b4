"""GCS, Graph-based Coordination Strategy (Ruan et al. 2022; thesis chapter 4 baseline, Table 4.2), on MAPPO.

The joint policy is factorised into a graph generator and a graph-conditioned policy
(original: Amanda-1997/GCS_aamas337, also LXXXXR/GCS_aamas337):

1. Graph generator (``graph_net_trans.py`` Actor_graph): input x_i = [o_i, one-hot(i), one-hot(last
   action of i)] (``rMAPPOPolicy.get_actions``); a GAT encoder over the fully connected agent graph
   (``GATEncoder``: GATConv layers of 8 units x ``gat_heads`` heads, attention dropout 0.3, ReLU between,
   the last layer one head back to the input width; PyG's self loops, so every agent also attends to
   itself); a pairwise decoder (``SingleLayerDecoder``) p_ij = sigmoid(w . relu(W_l e_i + W_r e_j)), the
   probability of the directed edge i -> j (i is a parent of j); a graph G ~ Bernoulli(p) off the diagonal.
2. Pruning to a DAG (``algorithms/utils/util.py`` ``pruning_1``, which get_actions calls): edges of G are
   removed in a uniformly random order until G is acyclic. That is: rank the sampled edges by a random
   score and keep the longest acyclic prefix; :func:`prune_to_dag` finds it by a binary search over the
   prefix length, batched over worlds (acyclicity by a transitive closure of ceil(log2 N) boolean
   squarings). ``prune: probability`` ranks by p_ij instead (util.py ``pruning``: drop the least likely
   edges first). The original runs igraph per world; here nothing loops over worlds.
3. Acting in topological order (``algorithms/utils/act_graph.py`` ACTLayer.forward): agent j's logits
   are a head on [its MLP/GRU features, parents' actions], the parents' actions as an N x A block
   (slot i holds one-hot(a_i) when i is a parent of j, zeros otherwise; ``r_actor_critic.py``: head input
   hidden + n_agents * n_actions). The loop runs over depth levels (at most N): each level, the agents
   whose parents have all acted choose, vectorised over worlds. The stored log-prob of agent j is
   log pi(a_j | o_j, a_parents(j)); the joint action's log-prob is their sum, so PPO's per-agent ratios are
   the conditional ones (the original's evaluate_actions recomputes them from the stored parents' actions,
   as :meth:`GCSActor.sequence` does from the stored DAG and actions).
4. Losses (``r_mappo.py`` ppo_update): MAPPO's clipped surrogate + entropy + value loss, plus the
   generator's loss = -mean_t[log p(G_t) * sum_i A_i(t)] + h(P_t), h(A) = tr(exp(A o A)) - N (NOTEARS),
   on the edge-probability matrix. Where we differ: the original multiplies the *log-softmax of the
   probabilities over the batch dimension* (``f.log_softmax`` without ``dim``) by the summed advantages,
   which is not the log-likelihood of the sampled graph; we use the Bernoulli log-likelihood of the
   sample G_t (the score-function gradient the paper describes). The original's h uses the polynomial
   (I + M / N)^N in place of exp(M) (util.py ``matrix_poly``); we use the exact matrix exponential. Its
   h also includes the diagonal p_ii (never sampled); ours zeroes the diagonal. The generator's
   gradients are clipped separately (r_mappo.py: its own clip_grad_norm_ and Adam with lr = args.lr;
   Adam being per-parameter, one Adam over the three disjoint parameter sets is the same thing).

Asynchronous env (SPEC 7): "live" = ``valid & active``. An agent that does not act at a step chooses no
action then, so it is no parent and no child in that step's graph: edges are sampled (and enter the
log-likelihood and h) only between two live agents; its recorded action is masked out of every loss. The
generator's encoder reads every *valid* agent (finished agents leave every graph, SPEC 7), active or not:
it is the centralised module that the thesis credits with f_comm 1.0. The last action in x_i is the
agent's action at its latest decision (none, all zeros, at the episode's start).

Greedy evaluation (the original's ``act`` is not wired for the graph): the mode graph (p_ij > 0.5),
pruned by probability (deterministic), and each agent's argmax in topological order.

Communication statistics (update stats, logged as ``loss/<name>``): ``dag_edge_fraction`` = directed
agent pairs whose edge the pruned DAG keeps (a parent's action passes to its child), summed over the
iteration's steps, / (N (N-1) x steps): SPEC 7's f_comm normalisation for GCS's own action messages.
``generator_pair_fraction``: the same for the pairs the generator's encoder reads (both valid); 1.0 in the
synchronous env, the thesis's f_comm for GCS. The env's ``comm_frequency`` stays the env's own graph's.

Table B.2's "number of att heads 3" and "num layers 4" are the original's config.py ``--nhead 3`` and
``--num_layers 4``; in its code only the TransEncoder reads them, which Actor_graph leaves commented out
(the GAT encoder is used). We take B.2's 4 layers as the GAT encoder's depth (``gat_layers=2`` is the
code's GATEncoder); the 3 attention heads have nothing to configure here.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Optional

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn

from spacemarl.algorithms import register_algorithm
from spacemarl.algorithms.mappo import MAPPO, MAPPOConfig, _groups, node_feature_width
from spacemarl.errors import ConfigError, check_choice, check_range
from spacemarl.models import build_actor_critic, set_fast_paths
from spacemarl.models.actor_critic import AgentNet, RecurrentMLP, agent_masks
from spacemarl.models.dag import (acyclicity, is_acyclic, last_action_onehot, pair_mask,  # noqa: F401
                                 parent_actions, prune_to_dag)
from spacemarl.training.checkpoint import load_weights
from spacemarl.training.policy import n_actions_of
from spacemarl.training.ppo_update import masked_mean

PRUNE = ("random", "probability")


@dataclass
class GCSConfig(MAPPOConfig):
    """asyncMAPPO's settings (Table B.1, ``conf/algorithm/asyncmappo.yaml``) plus the graph generator's (Table B.2).

    MAPPOConfig's defaults are B.1's and GCS's train_mpe.sh's (lr 7e-4, ppo_epoch 10, num_mini_batch 1,
    clip 0.2, entropy 0.01, Huber 10, max_grad_norm 10 from config.py)."""

    name: str = "gcs"
    episodes_per_iteration: int = 1  # Table B.1 buffer length 125 = one async episode (asyncmappo.yaml)
    chunk_length: int = 25  # B.1's 10 does not divide 125 (asyncmappo.yaml's choice)
    gat_heads: int = 4  # Table B.2 "GAT Encoder num heads 4" (graph_net_trans.py GATConv(heads=gat_nhead))
    gat_layers: int = 4  # Table B.2 "num layers 4" (module docstring; the code's GATEncoder has 2)
    gat_hidden: int = 8  # graph_net_trans.py GATEncoder: GATConv(n_xdims, 8, heads=gat_nhead, concat=True)
    gat_dropout: float = 0.3  # graph_net_trans.py GATEncoder: GATConv(..., dropout=0.3) (training only)
    decoder_hidden: int = 64  # Table B.2 "decoder hidden dim 64" (config.py --decoder_hidden_dim 64)
    prune: str = "random"  # rMAPPOPolicy.get_actions calls util.py pruning_1 (random edge removal)
    acyclicity_coeff: float = 1.0  # r_mappo.py: loss_graph_actor = pg loss + loss_hA (weight 1)
    graph_loss_coeff: float = 1.0  # r_mappo.py: the generator's pg term, weight 1


# ---------------------------------------------------------------- networks
class DenseGATLayer(nn.Module):
    """PyG GATConv on a dense graph: e_ij = LeakyReLU_0.2(a_dst . W x_i + a_src . W x_j) over the allowed j
    (self included), softmax over j, attention dropout (training), heads concatenated or averaged, + bias."""

    def __init__(self, in_dim: int, out_dim: int, heads: int, concat: bool, dropout: float):
        super().__init__()
        self.heads, self.out_dim, self.concat, self.dropout = heads, out_dim, concat, dropout
        self.lin = nn.Linear(in_dim, heads * out_dim, bias=False)
        self.att_src = nn.Parameter(torch.empty(heads, out_dim))
        self.att_dst = nn.Parameter(torch.empty(heads, out_dim))
        self.bias = nn.Parameter(torch.zeros(heads * out_dim if concat else out_dim))
        for w in (self.lin.weight, self.att_src, self.att_dst):  # PyG: glorot
            nn.init.xavier_uniform_(w)

    def forward(self, x: Tensor, allowed: Tensor, gen: Optional[torch.Generator]) -> Tensor:
        """x [M, N, in], allowed [M, N, N] bool (row i: whom i attends to; the diagonal must be set)."""
        m, n, _ = x.shape
        h = self.lin(x).view(m, n, self.heads, self.out_dim).transpose(1, 2)  # [M, heads, N, F]
        a_src = (h * self.att_src.unsqueeze(1)).sum(-1)  # [M, heads, N]
        a_dst = (h * self.att_dst.unsqueeze(1)).sum(-1)
        e = F.leaky_relu(a_dst.unsqueeze(-1) + a_src.unsqueeze(-2), 0.2)  # [M, heads, i, j]
        e = e.masked_fill(~allowed.unsqueeze(1), -math.inf)
        alpha = torch.softmax(e, -1)
        if self.training and self.dropout > 0:
            keep = torch.rand(alpha.shape, generator=gen, device=alpha.device) >= self.dropout
            alpha = alpha * keep / (1 - self.dropout)
        out = alpha @ h  # [M, heads, N, F]
        out = out.transpose(1, 2).reshape(m, n, -1) if self.concat else out.mean(1)
        return out + self.bias


class GraphGenerator(nn.Module):
    """GAT encoder + pairwise decoder -> edge logits z_ij [..., N, N] (p_ij = sigmoid(z_ij), i -> j)."""

    def __init__(self, in_dim: int, heads: int = 4, layers: int = 4, hidden: int = 8, dropout: float = 0.3,
                 decoder_hidden: int = 64):
        super().__init__()
        dims = [in_dim] + [hidden * heads] * (layers - 1)
        self.gat = nn.ModuleList(DenseGATLayer(dims[k], hidden, heads, True, dropout) for k in range(layers - 1))
        self.gat.append(DenseGATLayer(dims[-1], in_dim, 1, False, dropout))  # GAT2: back to n_xdims, one head
        self.fc_l = nn.Linear(in_dim, decoder_hidden)
        self.fc_r = nn.Linear(in_dim, decoder_hidden)
        self.fc_out = nn.Linear(decoder_hidden, 1)
        for lin in (self.fc_l, self.fc_r, self.fc_out):  # SingleLayerDecoder.init_weights: xavier normal, 0 bias
            nn.init.xavier_normal_(lin.weight)
            nn.init.zeros_(lin.bias)

    def forward(self, x: Tensor, valid: Tensor, gen: Optional[torch.Generator] = None) -> Tensor:
        """x [..., N, in], valid [..., N] bool (who is read) -> logits [..., N, N]."""
        lead, n = x.shape[:-2], x.shape[-2]
        h = x.reshape(-1, n, x.shape[-1])
        v = valid.reshape(-1, n)
        eye = torch.eye(n, dtype=torch.bool, device=x.device)
        allowed = (v.unsqueeze(-2) & v.unsqueeze(-1)) | eye  # every valid agent; an invalid one reads itself only
        for k, layer in enumerate(self.gat):
            h = layer(h, allowed, gen)
            if k < len(self.gat) - 1:
                h = F.relu(h)
        hid = F.relu(self.fc_l(h).unsqueeze(2) + self.fc_r(h).unsqueeze(1))  # [M, i, j, H]
        return self.fc_out(hid).squeeze(-1).view(*lead, n, n)


class GCSActor(nn.Module):
    """The platform's actor body (MLP [+ GRU], its logit head removed) -> features; a head on [features,
    parents' actions] -> logits; and the graph generator. One per agent group, shared by its agents."""

    def __init__(self, backbone: AgentNet, n_agents: int, n_actions: int, obs_dim: int, a: GCSConfig):
        super().__init__()
        for m in backbone.modules():  # the body's output is its hidden features
            if isinstance(m, RecurrentMLP):
                m.head = nn.Identity()
        self.backbone, self.n_agents, self.n_actions = backbone, n_agents, n_actions
        hidden = backbone.core.hidden
        self.head = nn.Linear(hidden + n_agents * n_actions, n_actions)
        nn.init.orthogonal_(self.head.weight, 0.01)  # config.py --gain 0.01 (the action layer)
        nn.init.zeros_(self.head.bias)
        self.generator = GraphGenerator(obs_dim + n_agents + n_actions, a.gat_heads, a.gat_layers, a.gat_hidden,
                                        a.gat_dropout, a.decoder_hidden)

    def initial_state(self, b: int, n: int, device: Any = None) -> Tensor:
        return self.backbone.initial_state(b, n, device=device)

    def body_parameters(self) -> list[nn.Parameter]:
        return list(self.backbone.parameters()) + list(self.head.parameters())

    def logits(self, feat: Tensor, dag: Tensor, action: Tensor) -> Tensor:
        return self.head(torch.cat([feat, parent_actions(dag, action, self.n_actions)], -1))

    def generator_input(self, obs: Tensor, last: Tensor) -> Tensor:
        """[o_i, one-hot(i), one-hot(last action)] (rMAPPOPolicy.get_actions inputs_graph)."""
        n = obs.shape[-2]
        eye = torch.eye(n, dtype=obs.dtype, device=obs.device).expand(*obs.shape[:-2], n, n)
        return torch.cat([obs, eye, last_action_onehot(last, self.n_actions).to(obs.dtype)], -1)

    def sequence(self, agents: Any, h0: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        """Logits [*, T, N, A] of the recorded steps, each agent conditioned on its recorded parents' actions."""
        feat, h_last = self.backbone.sequence(agents, h0, is_init)
        return self.logits(feat, agents["graph"], agents["action"]), h_last

    def act_in_order(self, feat: Tensor, dag: Tensor, greedy: bool, gen: Optional[torch.Generator]
                     ) -> tuple[Tensor, Tensor]:
        """Actions and their conditional log-probs [B, N], agents choosing level by level along ``dag``."""
        b, n, _ = feat.shape
        action = torch.zeros(b, n, dtype=torch.long, device=feat.device)
        logp = torch.zeros(b, n, dtype=feat.dtype, device=feat.device)
        done = torch.zeros(b, n, dtype=torch.bool, device=feat.device)
        gumbel = None
        if not greedy:  # one Gumbel draw per agent: argmax(log pi + g) is a sample of pi
            u = torch.rand(b, n, self.n_actions, generator=gen, device=feat.device, dtype=feat.dtype)
            gumbel = -(-(u.clamp_min(1e-20)).log()).log()
        for _ in range(n):
            waiting = (dag & ~done.unsqueeze(-1)).any(-2)  # j has a parent that has not acted
            ready = ~done & ~waiting
            lp = torch.log_softmax(self.logits(feat, dag, action), -1)
            choice = lp.argmax(-1) if greedy else (lp + gumbel).argmax(-1)
            action = torch.where(ready, choice, action)
            logp = torch.where(ready, lp.gather(-1, choice.unsqueeze(-1)).squeeze(-1), logp)
            done = done | ready
            if bool(done.all()):
                break
        return action, logp


def _live_valid(actor: GCSActor, agents: Any) -> tuple[Tensor, Tensor]:
    """(live, valid) [*, N] bool of ``agents`` as the actor reads them (all true without masks)."""
    inp = actor.backbone._inputs(agents)
    obs = agents["observation"]
    ones = torch.ones(obs.shape[:-1], dtype=torch.bool, device=obs.device)
    live = agent_masks(inp)
    valid = inp.get("valid", None) if "valid" in inp.keys() else None
    return (ones if live is None else live), (ones if valid is None else valid.to(torch.bool))


class GCSPolicy:
    """Samples (or, greedy, takes the mode of) a graph per world, prunes it to a DAG and acts in its
    topological order. State per group: (actor state, each agent's last action). Records ``action``,
    ``sample_log_prob``, ``actor_h``, ``last_action``, ``graph_sample`` (before pruning) and ``graph``."""

    def __init__(self, actors: dict[str, GCSActor], generator: Optional[torch.Generator] = None,
                 prune: str = "random"):
        self.actors, self.generator, self.prune = actors, generator, prune

    def initial_state(self, td: TensorDictBase) -> dict[str, tuple[Tensor, Tensor]]:
        b = td.batch_size[0]
        out = {}
        for g, a in self.actors.items():
            n = td.get((g, "observation")).shape[1]
            out[g] = (a.initial_state(b, n, device=td.device), torch.full((b, n), -1, dtype=torch.long, device=td.device))
        return out

    @torch.no_grad()
    def act(self, td: TensorDictBase, state: dict[str, tuple[Tensor, Tensor]], greedy: bool,
            is_init: Optional[Tensor] = None) -> tuple[TensorDict, dict[str, tuple[Tensor, Tensor]]]:
        b = td.batch_size[0]
        if is_init is None:
            is_init = torch.zeros(b, dtype=torch.bool, device=td.device)
        gen = None if greedy else (self.generator or torch.Generator(device=td.device).manual_seed(0))
        out, new_state = {}, {}
        for g, actor in self.actors.items():
            agents = td.get(g)
            h, last = state[g]
            last = torch.where(is_init.unsqueeze(-1), torch.full_like(last, -1), last)
            feat, h_new = actor.backbone.step(agents, h, is_init)
            live, valid = _live_valid(actor, agents)
            obs = agents["observation"].to(feat.dtype)
            prob = torch.sigmoid(actor.generator(actor.generator_input(obs, last), valid))
            cand = pair_mask(live)
            if greedy:
                sample, score = (prob > 0.5) & cand, prob
            else:
                sample = (torch.rand(prob.shape, generator=gen, device=prob.device) < prob) & cand
                score = torch.rand(prob.shape, generator=gen, device=prob.device) if self.prune == "random" else prob
            dag = prune_to_dag(sample, score)
            action, logp = actor.act_in_order(feat, dag, greedy, gen)
            new_state[g] = (h_new, torch.where(live, action, last))
            rec = {"action": action}
            if not greedy:
                rec.update(sample_log_prob=logp, actor_h=h, last_action=last, graph_sample=sample, graph=dag)
            out[g] = rec
        return TensorDict(out, batch_size=td.batch_size, device=td.device), new_state


# ---------------------------------------------------------------- the learner
@register_algorithm("gcs", GCSConfig)
class GCS(MAPPO):
    """MAPPO with GCS's actor (graph generator + DAG-ordered, parent-conditioned actions) per agent group."""

    def __init__(self, cfg: Any, env: Any, device: torch.device):
        super().__init__(cfg, env, device)
        a = self.a
        for g in self.groups:
            n = env.observation_spec[g, "observation"].shape[-2]
            self.actors[g] = GCSActor(self.actors[g], n, n_actions_of(env, g), self.obs_dims[g], a).to(device)
        params = list(self.actors.parameters()) + list(self.critics.parameters())
        self.optimizer = torch.optim.Adam(params, lr=a.lr, eps=a.adam_eps, foreach=True if a.fast_update else None)
        self.actor_keys = [*self.actor_keys, "action", "graph"]
        self.dropout_gen = torch.Generator(device=device).manual_seed(cfg.seed + 3)

    @classmethod
    def validate(cls, cfg: Any) -> None:
        a = cfg.algorithm
        if cfg.model.name != "mlp":
            raise ConfigError(f"algorithm=gcs needs model=mlp (its actor is MAPPO's MLP with the parents' actions), "
                              f"got model={cfg.model.name}")
        MAPPO.validate(cfg)
        check_choice("algorithm.prune", a.prune, PRUNE)
        for key in ("gat_heads", "gat_layers", "gat_hidden", "decoder_hidden"):
            check_range(f"algorithm.{key}", getattr(a, key), 1)
        check_range("algorithm.gat_dropout", a.gat_dropout, 0.0, 1.0, high_inclusive=False)
        check_range("algorithm.acyclicity_coeff", a.acyclicity_coeff, 0.0)
        check_range("algorithm.graph_loss_coeff", a.graph_loss_coeff, 0.0)

    def collection_policy(self) -> GCSPolicy:
        self.actors.eval()
        return GCSPolicy(dict(self.actors), self.sample_gen, self.a.prune)

    def eval_policy(self) -> GCSPolicy:
        return GCSPolicy(dict(self.actors))

    def clip_groups(self) -> list[list[nn.Parameter]]:
        """Actor, critic and graph generator clipped separately (r_mappo.py ppo_update)."""
        body = [p for g in self.groups for p in self.actors[g].body_parameters()]
        gen = [p for g in self.groups for p in self.actors[g].generator.parameters()]
        return [body, list(self.critics.parameters()), gen]

    def graph_loss(self, gd: TensorDictBase, g: str) -> dict[str, Tensor]:
        """The generator's score-function loss and the acyclicity penalty over the recorded steps of ``gd``."""
        actor = self.actors[g]
        live = self.live(gd)
        valid = gd.get("valid") if self.decision_masks else torch.ones_like(live)
        obs = gd.get("observation").to(torch.float32)
        z = actor.generator(actor.generator_input(obs, gd.get("last_action")), valid, self.dropout_gen)
        cand = pair_mask(live)
        sample = gd.get("graph_sample")
        log_lik = torch.where(cand, torch.where(sample, F.logsigmoid(z), F.logsigmoid(-z)), torch.zeros_like(z))
        step_live = live.any(-1)  # world-steps where some agent decides
        team_adv = (gd.get("advantage") * live).sum(-1)  # r_mappo.py: adv summed over agents
        pg = -masked_mean(log_lik.sum((-1, -2)) * team_adv, step_live)
        h = masked_mean(acyclicity(torch.sigmoid(z) * cand), step_live)
        return {"loss_graph": self.a.graph_loss_coeff * pg + self.a.acyclicity_coeff * h, "loss_graph_pg": pg,
                "acyclicity": h}

    def _actor_loss(self, mb: TensorDict, g: str) -> dict[str, Tensor]:
        out = super()._actor_loss(mb, g)
        gl = self.graph_loss(mb.get(g), g)
        out["total"] = out["total"] + gl["loss_graph"]
        out.update(gl)
        return out

    def update(self, data: TensorDict) -> dict[str, float]:
        stats = super().update(data)
        for g in self.groups:
            gd = data.get(g)
            n = gd.get("action").shape[-1]
            steps = gd.get("action").shape[0] * gd.get("action").shape[1] * max(1, n * (n - 1))
            valid = gd.get("valid") if self.decision_masks else torch.ones_like(gd.get("valid"))
            suffix = "" if len(self.groups) == 1 else f"_{g}"
            stats[f"dag_edge_fraction{suffix}"] = float(gd.get("graph").sum()) / steps
            stats[f"generator_pair_fraction{suffix}"] = float(pair_mask(valid).sum()) / steps
        return stats

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["rng"]["dropout"] = self.dropout_gen.get_state()
        state["gcs"] = asdict(self.a)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.dropout_gen.set_state(state["rng"]["dropout"])

    @classmethod
    def policy_from_state(cls, state: dict[str, Any], env: Any) -> GCSPolicy:
        """Greedy GCS actors of a saved state for ``env`` (the same team size: the head reads N x A parents)."""
        a = GCSConfig(**state["gcs"])
        actors = {}
        for g in _groups(env):
            obs_dim = env.observation_spec[g, "observation"].shape[-1]
            n = env.observation_spec[g, "observation"].shape[-2]
            backbone, _ = build_actor_critic(state["model"], obs_dim=obs_dim, n_actions=n_actions_of(env, g),
                                             n_agents=n, node_features=node_feature_width(env, g))
            backbone.uses_masks = state.get("decision_masks", True)
            actor = GCSActor(backbone, n, n_actions_of(env, g), obs_dim, a)
            load_weights(actor, state["actor"][g], f"actor[{g}]", "checkpoint")
            set_fast_paths(actor, True)
            actors[g] = actor.to(env.device).eval()
        return GCSPolicy(actors)
