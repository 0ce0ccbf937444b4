"""TransfQMix (Gallici et al. 2023, "TransfQMix: Transformers for Leveraging the Graph Structure of
Multi-Agent Reinforcement Learning Problems"; mttga/pymarl_transformers), on the shared off-policy loop.

Agent, per agent i at step t (one network per agent group, shared by its agents):
  tokens  = [h_i(t-1), W_o o_i(t), W_e x_ij(t) + E(type_j) for every entity j]
  h_i(t)  = output at token 0 of a transformer (``depth`` blocks, ``heads`` heads of width ``emb``)
  Q_i(t)  = W_q h_i(t)
The hidden token is the recurrent state: zero at an episode start, carried between steps (and kept
unchanged at steps where the agent is not live, i.e. not ``valid & active``: those rows are not
computed, about half of them in the async env). x_ij are the entity graph's node features (SPEC 4:
[p_j - p_i, v_j - v_i, goal_j - p_i], type embedded), and ``edge_mask`` is the attention mask: an
entity outside agent i's sensing range, or an agent that is not live, is no key of i's attention
(and, since it would change nothing, it is dropped where it can be: each row's attended entities come
first, and only as many columns as the most any live row attends are embedded and computed).
The own-observation token o_i (our addition; the entity graph holds no absolute state of agent i,
its own node is not an edge) is always attended.
Fallback for env families without ``node_features`` (``info_mode`` local/global, ``env=rover_tower``):
the tokens are [h_i, W_o o_i], i.e. the observation as the agent's one entity token, one network per group.

Mixer, per step t (TransfQMix's monotonic transformer mixer):
  tokens   = [W_s^g o_k(t) for every agent k of every group g (the state entities),
              h_k(t) (agent hidden states: detached online, the target agents' for the target),
              z_1, z_2, z_3 (hypernetwork tokens, recurrent: zero at an episode start)]
  w1 = |out(h_k)| [N, emb],  b1 = out(z_1),  w2 = |out(z_2)| [emb, 1],  b2 = ReLU(W_b out(z_3))
  Q_tot = ELU(q^T w1 + b1) w2 + b2,  and z(t+1) = out(z)   (so dQ_tot / dQ_k >= 0)
The state entities are every agent's local observation (SPEC 4), as the platform's QMIX state;
agents that are not live leave the mixer's attention (masked keys) and contribute Q = 0.

Loss: mean over steps of 0.5 (Q_tot(t) - G_t)^2 with G_t the TD(lambda) return
(:func:`spacemarl.training.td_lambda.lambda_returns`) on the target mixer's Q_tot^target(t+1) at the
online argmax actions (double Q, nq_transf_learner). Targets bootstrap through the time limit as in
:mod:`spacemarl.algorithms.value_decomposition`.
Not modelled: dropout (0 in transf_qmix.yaml), SMAC's per-action-group output heads.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict
from torch import Tensor, nn
from torch.nn import functional as F

from spacemarl.algorithms import register_algorithm
from spacemarl.errors import ConfigError, check_range
from spacemarl.models.actor_critic import AgentNet, agent_masks
from spacemarl.models.ops import attended_first
from spacemarl.training.offpolicy import OffPolicyAlgorithm, OffPolicyConfig
from spacemarl.training.ppo_update import masked_mean
from spacemarl.training.td_lambda import lambda_returns

GRAPH_TOKENS = ("node_features", "node_type", "edge_mask")


@dataclass
class TransfQMixConfig(OffPolicyConfig):
    """TransfQMix; ``tq``: mttga/pymarl_transformers src/config/algs/transf_qmix.yaml, ``pm``: its
    src/config/default.yaml, ``nq``: src/learners/nq_transf_learner.py. (Thesis Appendix B lists no
    TransfQMix values.) The rest: :class:`OffPolicyConfig`."""

    name: str = "transfqmix"
    lr: float = 1e-3  # tq: lr
    adam_eps: float = 1e-8  # nq: torch.optim.Adam with its default eps
    weight_decay: float = 0.0  # tq: weight_decay
    gamma: float = 0.99  # pm: gamma
    max_grad_norm: float = 10.0  # pm: grad_norm_clip
    buffer_episodes: int = 5000  # tq: buffer_size
    batch_episodes: int = 32  # tq: batch_size
    warmup_episodes: int = 32  # pymarl trains once the buffer can sample batch_size episodes
    epsilon_start: float = 1.0  # tq: epsilon_start
    epsilon_end: float = 0.05  # tq: epsilon_finish
    epsilon_anneal_frames: int = 100_000  # tq: epsilon_anneal_time
    train_interval_episodes: int = 1  # pymarl: one train step per collected episode
    target_update: str = "hard"  # tq: target_update_interval (a copy every 200 episodes)
    hard_update_interval_episodes: int = 200  # tq: target_update_interval
    double_q: bool = True  # nq: target Q at the online net's argmax
    reward_normalization: bool = False  # pymarl envs/mpe/spread.yaml: standardise_rewards False
    feature_normalization: bool = False  # n_transf_agent.py: raw features into a Linear embedding (not read)
    emb: int = 32  # tq: emb
    heads: int = 4  # tq: heads
    depth: int = 2  # tq: depth
    ff_hidden_mult: int = 4  # tq: ff_hidden_mult
    mixer_emb: int = 32  # tq: mixer_emb (must equal emb: the agents' hidden states are mixer tokens)
    mixer_heads: int = 4  # tq: mixer_heads
    mixer_depth: int = 2  # tq: mixer_depth
    td_lambda: float = 0.6  # tq: td_lambda


class TransformerBlock(nn.Module):
    """Post-norm block as in pymarl_transformers' layer/transformer.py: ``heads`` heads of width ``emb``
    each, x = LN(Attn(x) + x), x = LN(FF(x) + x). Queries are the first ``n_out`` tokens (all: None);
    ``mask`` [M, K] bool: True where a token is attended as a key."""

    def __init__(self, emb: int, heads: int, ff_mult: int):
        super().__init__()
        self.emb, self.heads = emb, heads
        self.to_qkv = nn.Linear(emb, 3 * emb * heads, bias=False)
        self.unify = nn.Linear(emb * heads, emb)
        self.norm1, self.norm2 = nn.LayerNorm(emb), nn.LayerNorm(emb)
        self.ff = nn.Sequential(nn.Linear(emb, ff_mult * emb), nn.ReLU(), nn.Linear(ff_mult * emb, emb))

    def forward(self, x: Tensor, mask: Tensor, n_out: int | None = None) -> Tensor:
        m, k_len, h, e = x.shape[0], x.shape[1], self.heads, self.emb
        q, k, v = self.to_qkv(x).view(m, k_len, 3, h, e).permute(2, 0, 3, 1, 4)  # [M, heads, K, emb] each
        if n_out is not None:
            q, x = q[:, :, :n_out], x[:, :n_out]
        # plain masked softmax attention: on tiny token sets it is much faster on CPU than SDPA's kernels
        logits = (q @ k.transpose(-1, -2)) / e ** 0.5
        att = torch.softmax(logits.masked_fill(~mask[:, None, None, :], -torch.inf), -1) @ v
        x = self.norm1(self.unify(att.transpose(1, 2).reshape(m, x.shape[1], h * e)) + x)
        return self.norm2(self.ff(x) + x)


class Transformer(nn.Module):
    """``depth`` self-attention blocks over tokens x [M, K, emb]; only the first ``n_out`` tokens of the
    last block are computed (the ones read out)."""

    def __init__(self, emb: int, heads: int, depth: int, ff_mult: int):
        super().__init__()
        self.blocks = nn.ModuleList(TransformerBlock(emb, heads, ff_mult) for _ in range(depth))

    def forward(self, x: Tensor, mask: Tensor, n_out: int | None = None) -> Tensor:
        for i, blk in enumerate(self.blocks):
            x = blk(x, mask, n_out if i == len(self.blocks) - 1 else None)
        return x


class TransfAgent(nn.Module):
    """The TransfQMix agent (module docstring) with the recurrent-net interface of :class:`AgentNet`
    (``initial_state``, ``step``, ``sequence``, ``sequence_states``); its state is the hidden token."""

    def __init__(self, obs_dim: int, n_actions: int, emb: int, heads: int, depth: int, ff_mult: int,
                 entity_features: int = 0, n_types: int = 0):
        super().__init__()
        self.emb, self.graph = emb, entity_features > 0
        self.obs_embed = nn.Linear(obs_dim, emb)
        if self.graph:
            self.entity_embed = nn.Linear(entity_features, emb)
            self.type_embed = nn.Embedding(n_types, emb)
        self.transformer = Transformer(emb, heads, depth, ff_mult)
        self.q = nn.Linear(emb, n_actions)

    @property
    def state_size(self) -> int:
        return self.emb

    @property
    def out_dim(self) -> int:
        return self.q.out_features

    def initial_state(self, batch_shape: int | tuple[int, ...] | torch.Size, n_agents: int,
                      device: torch.device | str | None = None) -> Tensor:
        """Zero hidden token [*batch_shape, N, emb]."""
        if isinstance(batch_shape, int):
            batch_shape = (batch_shape,)
        return torch.zeros(*batch_shape, n_agents, self.emb, device=device or self.q.weight.device)

    def tokens(self, agents) -> tuple[Tensor, Tensor]:
        """Input tokens [*, N, 1 + K', emb] (own observation, then the entities) and their key mask.

        Each row's attended entities come first, in their order, then masked padding, cut to K' columns:
        the most that any computed row (a live one; every row without masks) attends. A masked entity is
        a masked key of every block, and its outputs are read only as masked keys of later blocks, so
        dropping it changes no value or gradient. A row that is not live may lose attended entities
        here: its tokens are not used (:meth:`_core` keeps its h)."""
        obs_tok = self.obs_embed(agents["observation"]).unsqueeze(-2)
        if not self.graph:
            return obs_tok, torch.ones(obs_tok.shape[:-1], dtype=torch.bool, device=obs_tok.device)
        try:
            nf, nt, edge = (agents[k] for k in GRAPH_TOKENS)
        except KeyError as err:
            raise KeyError(f"TransfAgent(entity_features>0) needs agents entries {GRAPH_TOKENS} "
                           f"(env info_mode='graph'); missing {err}")
        edge = edge.to(torch.bool)
        live = agent_masks(agents)  # agents are entities 0..N-1; one that is not live sends nothing
        if live is not None:
            n, e = edge.shape[-2:]
            edge = edge & torch.cat([live, live.new_ones(*live.shape[:-1], e - n)], -1).unsqueeze(-2)
        idx = attended_first(edge, live)
        edge, nt = edge.gather(-1, idx), nt.gather(-1, idx)
        nf = nf.gather(-2, idx.unsqueeze(-1).expand(*idx.shape, nf.shape[-1]))
        ent_tok = self.entity_embed(nf) + self.type_embed(nt)
        return torch.cat([obs_tok, ent_tok], -2), torch.cat([edge.new_ones(*edge.shape[:-1], 1), edge], -1)

    def _core(self, h: Tensor, tok: Tensor, mask: Tensor, init: Tensor, live: Tensor | None) -> Tensor:
        """One recurrent step on [*, N] rows: h [*, N, emb], tok [*, N, K, emb] -> h_new [*, N, emb]."""
        h = torch.where(init.unsqueeze(-1), torch.zeros_like(h), h)
        lead, k = tok.shape[:-2], tok.shape[-2]
        h_rows, tok, mask = h.reshape(-1, self.emb), tok.reshape(-1, k, self.emb), mask.reshape(-1, k)
        if live is None:
            return self._transform(h_rows, tok, mask).view(*lead, self.emb)
        rows = live.reshape(-1).nonzero().squeeze(-1)  # only live rows are computed; the others keep h
        out = self._transform(h_rows[rows], tok[rows], mask[rows])
        return h_rows.index_copy(0, rows, out).view(*lead, self.emb)

    def _transform(self, h: Tensor, tok: Tensor, mask: Tensor) -> Tensor:
        """The new hidden token of rows h [M, emb] with tokens [M, K, emb] and key mask [M, K]; the tokens after
        the last one any of these rows attends change nothing and are left out (:meth:`tokens` puts the
        attended ones first, so this keeps the most that one of the rows attends)."""
        attended = mask.any(0).nonzero()
        k = int(attended.max()) + 1 if attended.numel() else 0
        x = torch.cat([h.unsqueeze(-2), tok[:, :k]], -2)
        mask = mask[:, :k]
        return self.transformer(x, torch.cat([mask.new_ones(mask.shape[0], 1), mask], -1), n_out=1)[:, 0]

    def step(self, agents, h: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        """agents [*, N], h [*, N, emb], is_init [*] / [*, 1] / [*, N] -> (Q [*, N, A], h_new [*, N, emb])."""
        tok, mask = self.tokens(agents)
        init = AgentNet._agent_mask(is_init, tok.shape[:-2])
        h_new = self._core(h, tok, mask, init, agent_masks(agents))
        return self.q(h_new), h_new

    def sequence_states(self, agents, h0: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """agents [*, T, N], h0 [*, N, emb], is_init [*, T] / [*, T, 1] / [*, T, N]
        -> (Q [*, T, N, A], h_last [*, N, emb], states [*, T, N, emb])."""
        tok, mask = self.tokens(agents)  # embeddings of every step at once; the recurrence loops over T
        init = AgentNet._agent_mask(is_init, tok.shape[:-2])
        live = agent_masks(agents)
        h, states = h0, []
        lives = [None] * tok.shape[-4] if live is None else live.unbind(-2)
        for tok_t, mask_t, init_t, live_t in zip(tok.unbind(-4), mask.unbind(-3), init.unbind(-2), lives):
            h = self._core(h, tok_t, mask_t, init_t, live_t)
            states.append(h)
        hs = torch.stack(states, -3)
        return self.q(hs), h, hs

    def sequence(self, agents, h0: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        q, h, _ = self.sequence_states(agents, h0, is_init)
        return q, h


class TransfMixer(nn.Module):
    """TransfQMix's monotonic transformer mixer (module docstring) over every agent of every group."""

    def __init__(self, obs_dims: dict[str, int], emb: int, heads: int, depth: int, ff_mult: int):
        super().__init__()
        self.emb = emb
        self.state_embed = nn.ModuleDict({g: nn.Linear(d, emb) for g, d in obs_dims.items()})
        self.transformer = Transformer(emb, heads, depth, ff_mult)
        self.hyper_b2 = nn.Linear(emb, 1)

    def state_tokens(self, obs: dict[str, Tensor]) -> Tensor:
        """Every group's observations [E, T, N_g, d_g] -> state tokens [E, T, N, emb] (groups in order)."""
        return torch.cat([self.state_embed[g](o) for g, o in obs.items()], -2)

    def mix_step(self, q: Tensor, state: Tensor, hidden: Tensor, hyper: Tensor, live: Tensor
                 ) -> tuple[Tensor, Tensor]:
        """q [M, N], state and hidden [M, N, emb], hyper [M, 3, emb], live [M, N] -> (Q_tot [M], hyper_new)."""
        n = q.shape[-1]
        x = torch.cat([hidden, hyper, state], 1)  # the state tokens last: the last block reads only the others
        mask = torch.cat([live, live.new_ones(live.shape[0], 3), live], 1)
        out = self.transformer(x, mask, n_out=n + 3)
        w1, b1, w2 = out[:, :n].abs(), out[:, n], out[:, n + 1].abs()
        b2 = F.relu(self.hyper_b2(out[:, n + 2])).squeeze(-1)
        hidden_layer = F.elu(torch.einsum("mn,mne->me", q, w1) + b1)
        return (hidden_layer * w2).sum(-1) + b2, out[:, n:]

    def forward(self, q: Tensor, state: Tensor, hidden: Tensor, live: Tensor, is_init: Tensor) -> Tensor:
        """Q_tot [E, T] of q [E, T, N], state tokens and agent hidden states [E, T, N, emb], live [E, T, N],
        is_init [E, T] (the hypernetwork tokens restart at zero there)."""
        hyper = q.new_zeros(q.shape[0], 3, self.emb)
        out = []
        steps = zip(q.unbind(1), state.unbind(1), hidden.unbind(1), live.unbind(1), is_init.unbind(1))
        for q_t, state_t, hidden_t, live_t, init_t in steps:  # the hypernetwork tokens are recurrent
            hyper = torch.where(init_t[:, None, None], torch.zeros_like(hyper), hyper)
            q_tot, hyper = self.mix_step(q_t, state_t, hidden_t, hyper, live_t)
            out.append(q_tot)
        return torch.stack(out, 1)


@register_algorithm("transfqmix", TransfQMixConfig)
class TransfQMix(OffPolicyAlgorithm):
    """One :class:`TransfAgent` per agent group, one :class:`TransfMixer`, one Adam."""

    @classmethod
    def validate(cls, cfg: Any) -> None:
        super().validate(cfg)
        a = cfg.algorithm
        for key in ("emb", "heads", "depth", "ff_hidden_mult", "mixer_emb", "mixer_heads", "mixer_depth"):
            check_range(f"algorithm.{key}", getattr(a, key), 1)
        check_range("algorithm.td_lambda", a.td_lambda, 0.0, 1.0)
        if a.mixer_emb != a.emb:
            raise ConfigError(f"algorithm.mixer_emb={a.mixer_emb} must equal algorithm.emb={a.emb}: the agents' "
                              "hidden states are tokens of the mixer")
        if a.feature_normalization:
            raise ConfigError("algorithm.feature_normalization=true is not read by algorithm=transfqmix (its "
                              "tokens are linear embeddings of the raw features); valid: false")

    def build(self, env: Any) -> None:
        a = self.a
        spec = env.observation_spec
        graph = all((g, "node_features") in spec.keys(True) for g in self.groups)
        self.stored_obs_keys = ("observation", *GRAPH_TOKENS) if graph else ("observation",)
        agents = {}
        for g in self.groups:
            feats = spec[g, "node_features"].shape[-1] if graph else 0
            types = int(spec[g, "node_type"].space.n) if graph else 0
            agents[g] = TransfAgent(self.obs_dims[g], self.n_actions[g], a.emb, a.heads, a.depth, a.ff_hidden_mult,
                                    feats, types)
        self.online["q"] = nn.ModuleDict(agents)
        self.online["mixer"] = TransfMixer(self.obs_dims, a.mixer_emb, a.mixer_heads, a.mixer_depth, a.ff_hidden_mult)
        self.optimizer = self.adam(self.online.parameters())

    def acting_nets(self, which: nn.ModuleDict) -> dict[str, nn.Module]:
        return dict(which["q"])

    @staticmethod
    def _states(net: TransfAgent, gd, is_init: Tensor) -> tuple[Tensor, Tensor]:
        """Q [E, T, N, A] and hidden states [E, T, N, emb] over whole episodes from a zero state."""
        q, _, hs = net.sequence_states(gd, net.initial_state(gd.batch_size[0], gd.batch_size[-1]), is_init)
        return q, hs

    def train_step(self, batch: TensorDict) -> dict[str, Tensor]:
        a = self.a
        is_init = batch.get("is_init")
        continues, has_target = self.bootstrap_masks(batch)
        chosen, best_tgt, hid, hid_tgt, lives, obs, team_r = [], [], [], [], [], {}, 0.0
        for g in self.groups:
            gd = batch.get(g)
            live = gd.get("valid") & gd.get("active")
            q, hs = self._states(self.online["q"][g], gd, is_init)
            chosen.append(q.gather(-1, gd.get("action").unsqueeze(-1)).squeeze(-1) * live)
            with torch.no_grad():
                q_tgt, hs_tgt = self._states(self.target["q"][g], gd, is_init)
                best = (q if a.double_q else q_tgt).argmax(-1, keepdim=True)
                best_tgt.append(q_tgt.gather(-1, best).squeeze(-1) * live)
            hid.append(hs.detach())  # nq_transf_learner: the mixer does not train the agents' hidden states
            hid_tgt.append(hs_tgt)
            lives.append(live)
            obs[g] = gd.get("observation") * live.unsqueeze(-1)
            team_r = team_r + (self.rewards(gd, g) * gd.get("valid")).sum(-1)
        live = torch.cat(lives, -1)
        mixer, target_mixer = self.online["mixer"], self.target["mixer"]
        q_tot = mixer(torch.cat(chosen, -1), mixer.state_tokens(obs), torch.cat(hid, -2), live, is_init)
        with torch.no_grad():
            q_tot_tgt = target_mixer(torch.cat(best_tgt, -1), target_mixer.state_tokens(obs), torch.cat(hid_tgt, -2),
                                     live, is_init)
            y = lambda_returns(team_r, self.next_step(q_tot_tgt), continues, has_target, a.gamma, a.td_lambda)
        loss = masked_mean(0.5 * (q_tot - y) ** 2, has_target)
        grad = self.optimize(loss, self.optimizer, list(self.online.parameters()), "TD")
        return {"loss_td": loss.detach(), "q_tot": q_tot.detach().mean(), "grad_norm": grad}
