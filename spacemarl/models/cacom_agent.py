"""CACOM's agent network (Li and Zhang 2024; LXXXXR/CACOM ``cacom_agent.py``), batched over worlds,
agents and agent pairs: observation-segment and entity tokens, the two-stage communication (a coarse
broadcast request, attention-personalised replies), the learned gate that prunes links, learned
step-size quantisation of messages, and the GRU agent. The learner and its losses are
:mod:`spacemarl.algorithms.cacom`, whose docstring writes the whole computation out.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from spacemarl.models.actor_critic import AgentNet, agent_masks

GRAPH_TOKENS = ("node_features", "node_type", "edge_mask")


# ---------------------------------------------------------------- learned step-size quantisation
class LSQQuantiser(nn.Module):
    """Learned step-size quantisation (Esser et al. 2020), symmetric, one step size s (init 1, as the
    original's LsqQuan in src/modules/agents/rnn_agent.py, which follows zhutmost/lsq-net).

    forward:  q(x) = round(clamp(x / s, -Q, Q)) * s  with Q = 2^(bits-1) - 1
    gradient: round is straight-through, so dq/dx = 1 inside [-Q s, Q s] and 0 outside; dq/ds =
              g (round(x/s) - x/s) inside, g (+-Q) outside, with LSQ's scale g = 1 / sqrt(Q numel(x)).
    """

    def __init__(self, bits: int):
        super().__init__()
        self.q_max = 2 ** (bits - 1) - 1
        self.step = nn.Parameter(torch.ones(1))

    def forward(self, x: Tensor) -> Tensor:
        g = 1.0 / math.sqrt(self.q_max * x.numel())
        s = (self.step - self.step * g).detach() + self.step * g  # value s, gradient scaled by g
        v = torch.clamp(x / s, -self.q_max, self.q_max)
        v = (v.round() - v).detach() + v  # straight-through round
        return v * s


def masked_attention(q: Tensor, k: Tensor, v: Tensor, key_mask: Tensor) -> Tensor:
    """softmax(q k^T / sqrt(d)) v over the keys where ``key_mask`` [*, K] (bool) is True; q [*, M, d]."""
    logits = (q @ k.transpose(-1, -2)) / math.sqrt(q.shape[-1])
    return torch.softmax(logits.masked_fill(~key_mask.unsqueeze(-2), -torch.inf), -1) @ v


def feed_forward(d_in: int, hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, hidden), nn.LeakyReLU(), nn.Linear(hidden, d_out))  # ag: LeakyReLU


class CACOMGate(nn.Module):
    """Link gate (ExpGate): logits [*, N_recv, N_send, 2] of sender j's features against receiver i's request;
    class 0 keeps the link, class 1 prunes it."""

    def __init__(self, encode_dim: int, request_dim: int, n_tokens: int):
        super().__init__()
        self.k, self.q = nn.Linear(encode_dim, encode_dim), nn.Linear(request_dim, encode_dim)
        self.out = nn.Linear(n_tokens, 2)

    def forward(self, feat: Tensor, tmask: Tensor, request: Tensor) -> Tensor:
        k = self.k(feat) * tmask.unsqueeze(-1)  # [*, N_send, S, enc]; a sender's missing tokens score 0
        q = self.q(request)  # [*, N_recv, enc]
        scores = torch.einsum("...ie,...jse->...ijs", q, k)  # ExpGate: q . k per token, no scaling
        return self.out(scores)


class CACOMAgent(nn.Module):
    """The CACOM agent network (module docstring) with the recurrent-net interface of :class:`AgentNet`
    (``initial_state``, ``step``, ``sequence``); its recurrent state is the GRU's h [*, N, hidden]."""

    def __init__(self, obs_dim: int, n_actions: int, n_agents: int, hidden: int, segments: list[tuple[int, int]],
                 encode_dim: int, request_dim: int, response_dim: int, ff_mult: int, bits: int,
                 entity_features: int = 0, n_types: int = 0, n_entities: int = 0):
        super().__init__()
        self.n_agents, self.hidden, self.enc, self.n_actions = n_agents, hidden, encode_dim, n_actions
        self.segments, self.graph = segments, entity_features > 0
        self.n_tokens = sum(c for c, _ in segments) + (n_entities if self.graph else 0)
        s, e = self.n_tokens, encode_dim
        self.seg_encoders = nn.ModuleList(nn.Linear(n, e) for _, n in segments)  # ag: one encoder per segment
        if self.graph:  # one encoder per entity type (the original's per-segment encoders, segments = types)
            self.n_types = n_types
            self.entity_encoder = nn.Linear(entity_features, e * n_types)
        self.input_kqv = nn.Linear(e, 3 * e)
        self.input_ff = feed_forward(e, ff_mult * e, e)
        self.request = nn.Linear(hidden + s * e, request_dim)
        self.response_kv, self.response_q = nn.Linear(e, 2 * e), nn.Linear(request_dim, e)
        self.response_ff = feed_forward(e, ff_mult * e, response_dim)
        self.feat_kqv = nn.Sequential(nn.LeakyReLU(), nn.Linear(e, 3 * e))  # ag: actor_feat_kqv
        self.msg_kqv = nn.Linear(response_dim, 3 * e)
        # ag: actor_linear over (n_agents - 1 + segments) tokens; here one slot per agent, one's own always empty
        self.to_rnn = nn.Linear((s + n_agents) * e, hidden)
        self.rnn = nn.GRUCell(hidden, hidden)
        self.q_head = nn.Linear(hidden, n_actions)
        self.pred_feat_kv, self.pred_msg_kqv = nn.Linear(e, 2 * e), nn.Linear(response_dim, 3 * e)
        self.pred_linear = nn.Linear(n_agents * e, n_agents * n_actions)
        self.gate = CACOMGate(e, request_dim, s)
        self.req_quant = LSQQuantiser(bits) if bits else nn.Identity()
        self.res_quant = LSQQuantiser(bits) if bits else nn.Identity()
        # True until start_train_gate frames: every candidate link is kept (the learner's all_through)
        self.register_buffer("gate_open", torch.tensor(True))

    # -------------------------------------------------------------- recurrent-net interface
    @property
    def state_size(self) -> int:
        return self.hidden

    @property
    def out_dim(self) -> int:
        return self.n_actions

    def initial_state(self, batch_shape: int | tuple[int, ...] | torch.Size, n_agents: int,
                      device: torch.device | str | None = None) -> Tensor:
        if isinstance(batch_shape, int):
            batch_shape = (batch_shape,)
        return torch.zeros(*batch_shape, n_agents, self.hidden, device=device or self.q_head.weight.device)

    def gate_parameters(self) -> list[nn.Parameter]:
        return list(self.gate.parameters())

    # -------------------------------------------------------------- pieces
    def tokens(self, agents) -> tuple[Tensor, Tensor]:
        """Input tokens [*, N, S, enc] (segments, then entities) and their mask [*, N, S] (bool)."""
        obs = agents["observation"]
        toks, at = [], 0
        for (count, length), enc in zip(self.segments, self.seg_encoders):
            toks.append(enc(obs[..., at:at + count * length].unflatten(-1, (count, length))))
            at += count * length
        tok = torch.cat(toks, -2)
        mask = torch.ones(tok.shape[:-1], dtype=torch.bool, device=tok.device)
        if self.graph:
            try:
                nf, nt, edge = (agents[k] for k in GRAPH_TOKENS)
            except KeyError as err:
                raise KeyError(f"CACOMAgent with entity tokens needs agents entries {GRAPH_TOKENS} "
                               f"(env info_mode='graph'); missing {err}") from None
            ent = self.entity_encoder(nf).unflatten(-1, (self.n_types, self.enc))
            ent = ent.gather(-2, nt.long()[..., None, None].expand(*nt.shape, 1, self.enc)).squeeze(-2)
            edge = edge.to(torch.bool)
            live = agent_masks(agents)  # agents are entities 0..N-1; one that is not live is no token
            if live is not None:
                n, e = edge.shape[-2:]
                edge = edge & torch.cat([live, live.new_ones(*live.shape[:-1], e - n)], -1).unsqueeze(-2)
            tok, mask = torch.cat([tok, ent], -2), torch.cat([mask, edge], -1)
        return tok * mask.unsqueeze(-1), mask

    def encode(self, tok: Tensor, mask: Tensor) -> Tensor:
        """pre_comm's feature self-attention over one agent's tokens, residual, feed-forward (residual)."""
        k, q, v = self.input_kqv(tok).chunk(3, -1)  # ag: chunk order k, q, v
        feat = tok + masked_attention(q, k, v, mask)
        feat = feat + self.input_ff(feat)
        return feat * mask.unsqueeze(-1)

    def make_request(self, feat: Tensor, h: Tensor) -> Tensor:
        """Stage 1: request r_i [*, N, request_dim] from the GRU state and the features (quantised)."""
        return self.req_quant(self.request(torch.cat([h, feat.flatten(-2)], -1)))

    def respond(self, feat: Tensor, mask: Tensor, request: Tensor) -> Tensor:
        """Stage 2: reply of sender j to receiver i [*, N_recv, N_send, response_dim] (before gate and quantiser)."""
        k, v = self.response_kv(feat).chunk(2, -1)  # [*, N_send, S, enc]
        q = self.response_q(request)  # [*, N_recv, enc]
        logits = torch.einsum("...ie,...jse->...ijs", q, k) / math.sqrt(self.enc)
        # ag: softmax over the sender's tokens
        w = torch.softmax(logits.masked_fill(~mask.unsqueeze(-3), -torch.inf), -1)
        return self.response_ff(torch.einsum("...ijs,...jse->...ije", w, v))

    def candidates(self, live: Tensor | None, lead: torch.Size) -> Tensor:
        """[*, N_recv, N_send] bool: i != j, both live."""
        n = self.n_agents
        cand = ~torch.eye(n, dtype=torch.bool, device=self.q_head.weight.device).expand(*lead, n, n)
        if live is not None:
            cand = cand & live.unsqueeze(-1) & live.unsqueeze(-2)
        return cand

    def links(self, feat: Tensor, mask: Tensor, request: Tensor, cand: Tensor) -> Tensor:
        """Candidate links the gate keeps (all before start_train_gate); no gradient, as when acting."""
        if bool(self.gate_open):
            return cand
        with torch.no_grad():
            logits = self.gate(feat, mask, request)
        return cand & (logits[..., 0] > logits[..., 1])  # softmax(.)[0] > 0.5

    def messages(self, reply: Tensor, link: Tensor) -> Tensor:
        """What receivers get [*, N_recv, N_send, response_dim]: quantised replies on kept links, else 0."""
        return self.res_quant(reply * link.unsqueeze(-1))

    def receive(self, feat: Tensor, mask: Tensor, msg: Tensor, link: Tensor, h: Tensor) -> tuple[Tensor, Tensor]:
        """after_comm: attention over own features and the messages, then the GRU. -> (Q [*, N, A], h_new)."""
        k, q, v = self.feat_kqv(feat).chunk(3, -1)
        mk, mq, mv = self.msg_kqv(msg).chunk(3, -1)
        keys = torch.cat([mask, link], -1)
        z = masked_attention(torch.cat([q, mq], -2), torch.cat([k, mk], -2), torch.cat([v, mv], -2), keys)
        z = torch.cat([z[..., :self.n_tokens, :] + feat, z[..., self.n_tokens:, :]], -2) * keys.unsqueeze(-1)
        x = self.to_rnn(z.flatten(-2))
        lead = x.shape[:-1]
        h_new = self.rnn(x.reshape(-1, self.hidden), h.reshape(-1, self.hidden)).view(*lead, self.hidden)
        return self.q_head(h_new), h_new

    def predict_others(self, feat: Tensor, mask: Tensor, msg: Tensor, link: Tensor) -> Tensor:
        """calculate_aux_loss's predictor: Q-values of every sender j from receiver i's view [*, N_recv, N_send, A]."""
        k, v = self.pred_feat_kv(feat).chunk(2, -1)
        mk, mq, mv = self.pred_msg_kqv(msg).chunk(3, -1)
        x = masked_attention(mq, torch.cat([k, mk], -2), torch.cat([v, mv], -2), torch.cat([mask, link], -1))
        x = x * link.unsqueeze(-1)
        return self.pred_linear(x.flatten(-2)).unflatten(-1, (self.n_agents, self.n_actions))

    # -------------------------------------------------------------- steps
    def _comm_step(self, feat: Tensor, mask: Tensor, h: Tensor, init: Tensor, live: Tensor | None
                   ) -> dict[str, Tensor]:
        """One step of the two-stage communication for every world and agent at once."""
        h = torch.where(init.unsqueeze(-1), torch.zeros_like(h), h)
        request = self.make_request(feat, h)
        reply = self.respond(feat, mask, request)
        cand = self.candidates(live, feat.shape[:-3])
        link = self.links(feat, mask, request, cand)
        msg = self.messages(reply, link)
        q, h_new = self.receive(feat, mask, msg, link, h)
        if live is not None:
            h_new = torch.where(live.unsqueeze(-1), h_new, h)
        return {"q": q, "h": h_new, "h_in": h, "request": request, "reply": reply, "link": link, "cand": cand,
                "msg": msg}

    def step(self, agents, h: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        """agents [*, N], h [*, N, hidden], is_init [*] / [*, 1] / [*, N] -> (Q [*, N, A], h_new)."""
        tok, mask = self.tokens(agents)
        feat = self.encode(tok, mask)
        out = self._comm_step(feat, mask, h, AgentNet._agent_mask(is_init, feat.shape[:-2]), agent_masks(agents))
        return out["q"], out["h"]

    def sequence_parts(self, agents, h0: Tensor, is_init: Tensor) -> dict[str, Tensor]:
        """agents [*, T, N] -> every per-step quantity stacked on dim -3 of the agent dim (``q`` [*, T, N, A],
        ``link`` [*, T, N, N], ...), plus ``feat``, ``mask`` and ``h_last``. Features are computed for all
        steps at once; the recurrence (requests read h) loops over T."""
        tok, mask = self.tokens(agents)
        feat = self.encode(tok, mask)  # [*, T, N, S, enc]
        t_dim = feat.dim() - 4
        init = AgentNet._agent_mask(is_init, feat.shape[:-2])
        live = agent_masks(agents)
        h, outs = h0, []
        lives = [None] * feat.shape[t_dim] if live is None else live.unbind(t_dim)
        for f_t, m_t, i_t, l_t in zip(feat.unbind(t_dim), mask.unbind(t_dim), init.unbind(t_dim), lives):
            o = self._comm_step(f_t, m_t, h, i_t, l_t)
            h = o["h"]
            outs.append(o)
        parts = {k: torch.stack([o[k] for o in outs], t_dim) for k in outs[0]}
        parts.update(feat=feat, mask=mask, h_last=h)
        return parts

    def sequence(self, agents, h0: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        parts = self.sequence_parts(agents, h0, is_init)
        return parts["q"], parts["h_last"]
