"""DGN (Jiang et al. 2020, "Graph Convolutional Reinforcement Learning"): relation layers over each
agent's neighbourhood, one Q-network shared by every agent, DQN targets (thesis Table 3.1: local
information, neighbourhood communication).

Network, per agent i at one step (no recurrence, as in pytorch_DGN):
  h0_i = ReLU(W_e LayerNorm(o_i))                                  encoder of the local observation
  h(k)_i = ReLU(W_o [sum_j att_ij^m v^m(h(k-1)_j)]_m)  for k = 1, 2 relation layers, m over heads,
           att^m_i. = softmax_j(q^m(h_i) . k^m(h_j) / sqrt(d)) over j in N(i) + {i}
  Q_i(., a) = W_q [h0_i, h1_i, h2_i]                               (the paper concatenates every layer)
N(i): the agents within the sensing radius, i.e. the agent-agent edges of the entity graph (SPEC 4),
which is why DGN runs with ``info_mode=graph`` (it reads only ``observation`` and ``edge_mask``).
Loss: per live agent-step (Q_i(t, a_i) - y_i)^2 with y_i = r_i + gamma max_a Q^target_i(t', a) (argmax of the
online net with ``double_q``), t' the agent's next live step: t + 1 in a synchronous env, its next decision
in the async env (SPEC 7, one gamma per decision; ``env=async_satellite``, where an agent that does not act
at t is no neighbour either); none after a termination or an agent's finish, plus, when ``relation_coeff > 0`` (DGN+R's temporal
relation regulariser), relation_coeff * KL(att^target(t+1) || att(t)) averaged over layers and heads.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict
from torch import Tensor, nn

from spacemarl.algorithms import register_algorithm
from spacemarl.errors import ConfigError, check_range
from spacemarl.models.actor_critic import agent_masks
from spacemarl.training.decisions import at_next_decision
from spacemarl.training.offpolicy import OffPolicyAlgorithm, OffPolicyConfig
from spacemarl.training.ppo_update import masked_mean


@dataclass
class DGNConfig(OffPolicyConfig):
    """DGN; defaults from jiechuanjiang/pytorch_DGN where it has them, else :class:`OffPolicyConfig`."""

    name: str = "dgn"
    lr: float = 1e-4  # pytorch_DGN Surviving/config.py
    double_q: bool = False  # pytorch_DGN: plain max over the target net
    target_update: str = "polyak"
    polyak_tau: float = 0.02  # pytorch_DGN DGN+R/main.py: p_targ = 0.98 p_targ + 0.02 p, every train step
    heads: int = 4  # the paper's multi-head attention (the public code has 1 head); our choice of 4
    relation_layers: int = 2  # pytorch_DGN / paper: two relation (convolutional) layers
    relation_coeff: float = 0.0  # DGN+R temporal relation regulariser, off (pure DGN); DGN+R config: 0.1


class RelationLayer(nn.Module):
    """Masked multi-head dot-product attention over neighbours; returns (h_new [*, N, H], att [*, heads, N, N])."""

    def __init__(self, hidden: int, heads: int):
        super().__init__()
        if hidden % heads:
            raise ConfigError(f"model.hidden={hidden} must be divisible by algorithm.heads={heads} (DGN)")
        self.heads, self.d = heads, hidden // heads
        self.q, self.k, self.v = (nn.Linear(hidden, hidden) for _ in range(3))
        self.out = nn.Linear(hidden, hidden)

    def forward(self, h: Tensor, adj: Tensor) -> tuple[Tensor, Tensor]:
        *lead, n, hid = h.shape

        def split(x: Tensor) -> Tensor:  # [*, N, H] -> [*, heads, N, d]
            return torch.relu(x).view(*lead, n, self.heads, self.d).transpose(-3, -2)
        q, k, v = split(self.q(h)), split(self.k(h)), split(self.v(h))
        logits = q @ k.transpose(-1, -2) / math.sqrt(self.d)  # [*, heads, N, N]
        logits = logits.masked_fill(~adj.unsqueeze(-3), -1e9)  # finite: the regulariser takes logs
        att = torch.softmax(logits, -1)
        mixed = (att @ v).transpose(-3, -2).reshape(*lead, n, hid)
        return torch.relu(self.out(mixed)), att


class DGNNet(nn.Module):
    """The DGN Q-network with the recurrent-net API of :mod:`spacemarl.models` (its state is a dummy)."""

    state_size = 1

    def __init__(self, obs_dim: int, n_actions: int, hidden: int, heads: int, layers: int, feature_norm: bool):
        super().__init__()
        self.norm = nn.LayerNorm(obs_dim) if feature_norm else nn.Identity()
        self.encoder = nn.Linear(obs_dim, hidden)
        self.relations = nn.ModuleList(RelationLayer(hidden, heads) for _ in range(layers))
        self.head = nn.Linear(hidden * (layers + 1), n_actions)

    def q_and_attention(self, agents) -> tuple[Tensor, list[Tensor]]:
        """agents [*, N] with ``observation`` and ``edge_mask`` -> (Q [*, N, A], attention per layer)."""
        obs = agents["observation"]
        n = obs.shape[-2]
        adj = agents["edge_mask"][..., :n].to(torch.bool)  # agent j sends to agent i (entities 0..N-1 are agents)
        eye = torch.eye(n, dtype=torch.bool, device=obs.device)
        live = agent_masks(agents)  # valid & active: an agent that is not acting at t is no neighbour
        if live is not None:
            adj = adj & live.unsqueeze(-2)
        adj = adj | eye
        h = torch.relu(self.encoder(self.norm(obs)))
        feats, atts = [h], []
        for layer in self.relations:
            h, att = layer(h, adj)
            feats.append(h)
            atts.append(att)
        return self.head(torch.cat(feats, -1)), atts

    def initial_state(self, batch_shape, n_agents: int, device=None) -> Tensor:
        if isinstance(batch_shape, int):
            batch_shape = (batch_shape,)
        return torch.zeros(*batch_shape, n_agents, 1, device=device or self.head.weight.device)

    def step(self, agents, h: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        return self.q_and_attention(agents)[0], h

    def sequence(self, agents, h0: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        return self.q_and_attention(agents)[0], h0


@register_algorithm("dgn", DGNConfig)
class DGN(OffPolicyAlgorithm):
    """One DGN Q-network per agent group (agents of a group share it), one Adam."""

    stored_obs_keys = ("observation", "edge_mask")
    bootstraps_at_decisions = True  # each agent's target is at its own next decision (SPEC 7)

    @classmethod
    def validate(cls, cfg: Any) -> None:
        super().validate(cfg)
        a = cfg.algorithm
        check_range("algorithm.heads", a.heads, 1)
        check_range("algorithm.relation_layers", a.relation_layers, 1)
        check_range("algorithm.relation_coeff", a.relation_coeff, 0.0)
        if getattr(cfg.env, "info_mode", "graph") != "graph":
            raise ConfigError(f"algorithm=dgn needs info_mode=graph (its neighbourhoods are the graph's agent-agent "
                              f"edges), got info_mode={cfg.env.info_mode}")
        if cfg.model.recurrent:
            raise ConfigError("algorithm=dgn has no recurrent state (pytorch_DGN); set model.recurrent=false")

    def build(self, env: Any) -> None:
        a, m = self.a, self.cfg.model
        self.online["q"] = nn.ModuleDict({g: DGNNet(self.obs_dims[g], self.n_actions[g], m.hidden, a.heads,
                                                    a.relation_layers, a.feature_normalization) for g in self.groups})
        self.optimizer = self.adam(self.online.parameters())

    def acting_nets(self, which: nn.ModuleDict) -> dict[str, nn.Module]:
        return dict(which["q"])

    def train_step(self, batch: TensorDict) -> dict[str, torch.Tensor]:
        a = self.a
        done = batch.get("done")
        td_terms, reg_terms = [], []
        for g in self.groups:
            gd = batch.get(g)
            live = gd.get("valid") & gd.get("active")
            q, atts = self.online["q"][g].q_and_attention(gd)  # [E, T, N, A]
            chosen = q.gather(-1, gd.get("action").unsqueeze(-1)).squeeze(-1)
            with torch.no_grad():
                q_tgt, atts_tgt = self.target["q"][g].q_and_attention(gd)
                best = (q if a.double_q else q_tgt).argmax(-1, keepdim=True)
                # bootstrap from the agent's next decision (t + 1 in a synchronous env), one gamma per decision
                q_next, has_next, has_target = at_next_decision(q_tgt.gather(-1, best).squeeze(-1), live, batch,
                                                                gd.get("valid"))
                y = self.decision_rewards(gd, g) + a.gamma * has_next.to(q_next.dtype) * q_next
            td_terms.append(masked_mean((chosen - y) ** 2, live & has_target))
            if a.relation_coeff > 0:
                pairs = ~done  # steps with a next step in the same episode
                for att, att_t in zip(atts, atts_tgt):
                    nxt = self.next_step(att_t)  # target attention at t + 1
                    kl = (torch.xlogy(nxt, nxt) - nxt * att.clamp_min(1e-12).log()).sum(-1)  # [E, T, heads, N]
                    reg_terms.append(masked_mean(kl, (pairs.unsqueeze(-1) & live).unsqueeze(-2).expand_as(kl)))
        loss_td = torch.stack(td_terms).sum()
        loss_rel = torch.stack(reg_terms).mean() if reg_terms else torch.zeros((), device=loss_td.device)
        loss = loss_td + a.relation_coeff * loss_rel
        grad = self.optimize(loss, self.optimizer, list(self.online.parameters()), "TD")
        return {"loss_td": loss_td.detach(), "loss_relation": loss_rel.detach(), "grad_norm": grad}
