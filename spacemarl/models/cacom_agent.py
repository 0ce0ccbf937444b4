"""CACOM's agent network (Li and Zhang 2024; LXXXXR/CACOM ``cacom_agent.py``), batched over worlds,
agents and agent pairs: observation-segment and entity tokens, the two-stage communication (a coarse
broadcast request, attention-personalised replies), the learned gate that prunes links, learned
step-size quantisation of messages, and the GRU agent. The learner and its losses are
:mod:`spacemarl.algorithms.cacom`, whose docstring writes the whole computation out.

Compact tokens: an agent senses few of the entities (0.16 entities of 20 on average, 5 at most, in a
training batch of the async env at N = 10), and a masked token is no key anywhere and 0 wherever tokens
are flattened. So :meth:`CACOMAgent.features` keeps, per
agent, its segment tokens and then only the entities it senses (``attended_first``: S' = segments + the
most entities a live agent senses; each communication step drops the columns after the last one its
live agents have).
``slot`` [*, S'] says which of the S token positions each compact token is; the three layers that read
tokens by position (the request's and the GRU input's flattened tokens, the gate's per-token scores) get
them scattered back (:meth:`CACOMAgent.full_tokens`; masked positions 0, as before). Every value and
gradient that the learner reads is the one of computing all S tokens. Rows of agents that are not live
may lack entities, so their raw outputs (a gate logit toward or from such an agent, its received Q)
differ, and every consumer masks them (by the candidate links or liveness). Tensors without ``slot``
(None) are in the full layout.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from spacemarl.models.actor_critic import AgentNet, agent_masks
from spacemarl.models.ops import attended_first

GRAPH_TOKENS = ("node_features", "node_type", "edge_mask")


# ---------------------------------------------------------------- learned step-size quantisation
class LSQQuantiser(nn.Module):
    """Learned step-size quantisation (Esser et al. 2020), symmetric, one step size s (init 1, as the
    original's LsqQuan in src/modules/agents/rnn_agent.py, which follows zhutmost/lsq-net).

    forward:  q(x) = round(clamp(x / s, -Q, Q)) * s  with Q = 2^(bits-1) - 1
    gradient: round is straight-through, so dq/dx = 1 inside [-Q s, Q s] and 0 outside; dq/ds =
              g (round(x/s) - x/s) inside, g (+-Q) outside, with LSQ's scale g = 1 / sqrt(Q numel(x))
              (``numel`` overrides numel(x) where x is the live part of a larger, otherwise zero tensor).
    """

    def __init__(self, bits: int):
        super().__init__()
        self.q_max = 2 ** (bits - 1) - 1
        self.step = nn.Parameter(torch.ones(1))

    def forward(self, x: Tensor, numel: int | None = None) -> Tensor:
        """``numel``: the element count of LSQ's scale g where ``x`` is the live part of a larger tensor
        whose other elements are 0 (they add nothing to the gradient but count in g); default x.numel()."""
        g = 1.0 / math.sqrt(self.q_max * max(1, x.numel() if numel is None else numel))
        s = (self.step - self.step * g).detach() + self.step * g  # value s, gradient scaled by g
        v = torch.clamp(x / s, -self.q_max, self.q_max)
        v = (v.round() - v).detach() + v  # straight-through round
        return v * s


class Unquantised(nn.Module):
    """``discrete_bits=0``: messages pass unchanged (the quantiser's interface, no step size)."""

    def forward(self, x: Tensor, numel: int | None = None) -> Tensor:
        return x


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

    def forward(self, feat: Tensor, tmask: Tensor, request: Tensor, slot: Tensor | None = None) -> Tensor:
        """``slot`` [*, N_send, S']: the token position of each compact token (None: feat is in the full layout)."""
        k = self.k(feat) * tmask.unsqueeze(-1)  # [*, N_send, S', enc]; a sender's missing tokens score 0
        q = self.q(request)  # [*, N_recv, enc]
        scores = torch.einsum("...ie,...jse->...ijs", q, k)  # ExpGate: q . k per token, no scaling
        if slot is not None:  # back to the S positions that self.out weighs (missing ones score 0)
            at = slot.unsqueeze(-3).expand_as(scores)
            scores = scores.new_zeros(*scores.shape[:-1], self.out.in_features).scatter(-1, at, scores)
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
        self.n_segment_tokens = sum(c for c, _ in segments)
        self.n_tokens = self.n_segment_tokens + (n_entities if self.graph else 0)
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
        self.req_quant = LSQQuantiser(bits) if bits else Unquantised()
        self.res_quant = LSQQuantiser(bits) if bits else Unquantised()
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
    def _token_inputs(self, agents) -> tuple[Tensor, ...]:
        """(observation [*, N, obs]) and, with entity tokens, (node_features, node_type)."""
        if not self.graph:
            return (agents["observation"],)
        try:
            return agents["observation"], agents["node_features"], agents["node_type"]
        except KeyError as err:
            raise KeyError(f"CACOMAgent with entity tokens needs agents entries {GRAPH_TOKENS} "
                           f"(env info_mode='graph'); missing {err}") from None

    def token_mask(self, agents) -> Tensor:
        """[*, N, S] bool: the segment tokens always, an entity token where the agent senses it
        (``edge_mask``) and, for an agent entity (0..N-1), that agent is live."""
        obs = agents["observation"]
        seg = torch.ones(*obs.shape[:-1], self.n_segment_tokens, dtype=torch.bool, device=obs.device)
        if not self.graph:
            return seg
        edge = agents["edge_mask"].to(torch.bool)
        live = agent_masks(agents)
        if live is not None:
            n, e = edge.shape[-2:]
            edge = edge & torch.cat([live, live.new_ones(*live.shape[:-1], e - n)], -1).unsqueeze(-2)
        return torch.cat([seg, edge], -1)

    def embed(self, obs: Tensor, nf: Tensor | None = None, nt: Tensor | None = None) -> Tensor:
        """Unmasked tokens [*, S, enc] of observations [*, obs] (and entities nf [*, E, F], nt [*, E])."""
        toks, at = [], 0
        for (count, length), enc in zip(self.segments, self.seg_encoders):
            toks.append(enc(obs[..., at:at + count * length].unflatten(-1, (count, length))))
            at += count * length
        if self.graph:
            ent = self.entity_encoder(nf).unflatten(-1, (self.n_types, self.enc))
            toks.append(ent.gather(-2, nt.long()[..., None, None].expand(*nt.shape, 1, self.enc)).squeeze(-2))
        return torch.cat(toks, -2)

    def tokens(self, agents) -> tuple[Tensor, Tensor]:
        """Input tokens [*, N, S, enc] (segments, then entities), 0 where masked, and their mask [*, N, S], for
        every row (:meth:`features` embeds the live rows only)."""
        mask = self.token_mask(agents)
        return self.embed(*self._token_inputs(agents)) * mask.unsqueeze(-1), mask

    def features(self, agents) -> tuple[Tensor, Tensor, Tensor]:
        """pre_comm's features [*, N, S', enc] of the compact tokens (module docstring), their mask
        [*, N, S'] and ``slot`` [*, N, S'] (each one's position among the S tokens), computed for live
        agents only (features 0 for the others: an agent that is not live sends, receives and predicts
        nothing; its mask may then lack entities)."""
        mask, live = self.token_mask(agents), agent_masks(agents)
        live = torch.ones(mask.shape[:-1], dtype=torch.bool, device=mask.device) if live is None else live
        n_seg = self.n_segment_tokens
        slot = torch.arange(n_seg, device=mask.device).expand(*mask.shape[:-1], n_seg)
        if self.graph:  # segment tokens, then the entities each agent senses first
            slot = torch.cat([slot, attended_first(mask[..., n_seg:], live) + n_seg], -1)
        mask = mask.gather(-1, slot)
        rows = live.reshape(-1).nonzero().squeeze(-1)

        def pick(x: Tensor) -> Tensor:
            return x.reshape(-1, *x.shape[live.dim():])[rows]
        m, inputs = pick(mask), [pick(x) for x in self._token_inputs(agents)]
        if self.graph:  # the compact entities' features and types
            ent = pick(slot)[:, n_seg:] - n_seg
            inputs[1] = inputs[1].gather(-2, ent.unsqueeze(-1).expand(*ent.shape, inputs[1].shape[-1]))
            inputs[2] = inputs[2].gather(-1, ent)
        f = self.encode(self.embed(*inputs) * m.unsqueeze(-1), m)
        feat = f.new_zeros(live.numel(), *f.shape[1:]).index_copy(0, rows, f)
        return feat.view(*live.shape, *f.shape[1:]), mask, slot

    def full_tokens(self, x: Tensor, slot: Tensor | None) -> Tensor:
        """Compact tokens x [*, S', d] at their positions of the S tokens [*, S, d] (0 elsewhere); x as it
        is where ``slot`` is None. Exact: a row's slots are distinct, and x is 0 at its padding slots."""
        if slot is None:
            return x
        at = slot.unsqueeze(-1).expand_as(x)
        return x.new_zeros(*x.shape[:-2], self.n_tokens, x.shape[-1]).scatter(-2, at, x)

    def encode(self, tok: Tensor, mask: Tensor) -> Tensor:
        """pre_comm's feature self-attention over one agent's tokens, residual, feed-forward (residual)."""
        k, q, v = self.input_kqv(tok).chunk(3, -1)  # ag: chunk order k, q, v
        feat = tok + masked_attention(q, k, v, mask)
        feat = feat + self.input_ff(feat)
        return feat * mask.unsqueeze(-1)

    def make_request(self, feat: Tensor, h: Tensor, numel: int | None = None, slot: Tensor | None = None) -> Tensor:
        """Stage 1: request r_i [*, N, request_dim] from the GRU state and the features (quantised;
        ``numel`` as :class:`LSQQuantiser`'s)."""
        return self.req_quant(self.request(torch.cat([h, self.full_tokens(feat, slot).flatten(-2)], -1)), numel)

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

    def links(self, feat: Tensor, mask: Tensor, request: Tensor, cand: Tensor, slot: Tensor | None = None) -> Tensor:
        """Candidate links the gate keeps (all before start_train_gate); no gradient, as when acting."""
        if bool(self.gate_open):
            return cand
        with torch.no_grad():
            logits = self.gate(feat, mask, request, slot)
        return cand & (logits[..., 0] > logits[..., 1])  # softmax(.)[0] > 0.5

    def messages(self, reply: Tensor, link: Tensor, numel: int | None = None) -> Tensor:
        """What receivers get [*, N_recv, N_send, response_dim]: quantised replies on kept links, else 0."""
        return self.res_quant(reply * link.unsqueeze(-1), numel)

    def receive(self, feat: Tensor, mask: Tensor, msg: Tensor, link: Tensor, h: Tensor, slot: Tensor | None = None
                ) -> tuple[Tensor, Tensor]:
        """after_comm: attention over own features and the messages, then the GRU. -> (Q [*, N, A], h_new)."""
        k, q, v = self.feat_kqv(feat).chunk(3, -1)
        mk, mq, mv = self.msg_kqv(msg).chunk(3, -1)
        keys = torch.cat([mask, link], -1)
        z = masked_attention(torch.cat([q, mq], -2), torch.cat([k, mk], -2), torch.cat([v, mv], -2), keys)
        s = feat.shape[-2]
        own = self.full_tokens((z[..., :s, :] + feat) * mask.unsqueeze(-1), slot)
        x = self.to_rnn(torch.cat([own, z[..., s:, :] * link.unsqueeze(-1)], -2).flatten(-2))
        lead = x.shape[:-1]
        h_new = self.rnn(x.reshape(-1, self.hidden), h.reshape(-1, self.hidden)).view(*lead, self.hidden)
        return self.q_head(h_new), h_new

    def predict_others(self, feat: Tensor, mask: Tensor, msg: Tensor, link: Tensor) -> Tensor:
        """calculate_aux_loss's predictor: Q-values [*, N_send, A] of every sender j from receiver i's view,
        for receivers' features feat [*, S, enc], mask [*, S], messages msg [*, N_send, response_dim] and
        links [*, N_send] (``*``: any batch of receivers, such as [E, T, N_recv])."""
        k, v = self.pred_feat_kv(feat).chunk(2, -1)
        mk, mq, mv = self.pred_msg_kqv(msg).chunk(3, -1)
        x = masked_attention(mq, torch.cat([k, mk], -2), torch.cat([v, mv], -2), torch.cat([mask, link], -1))
        x = x * link.unsqueeze(-1)
        return self.pred_linear(x.flatten(-2)).unflatten(-1, (self.n_agents, self.n_actions))

    # -------------------------------------------------------------- steps
    def _comm_step(self, feat: Tensor, mask: Tensor, slot: Tensor, h: Tensor, init: Tensor, live: Tensor | None
                   ) -> dict[str, Tensor]:
        """One step of the two-stage communication for every world and agent at once, computed for the
        live receivers only: one that is not live receives nothing, keeps its GRU state and has Q = 0 (the
        TD loss multiplies it by live, and the env replaces its action by null), so each live receiver is
        a row with its N senders. Every output has the full shape [*, N, ...]; a non-live receiver's
        request, reply, links and message are 0. The compact tokens are trimmed after the last one this
        step's live agents have (a sender that is not live may lose tokens: it is nobody's link)."""
        lead, n, hidden = feat.shape[:-3], self.n_agents, self.hidden
        w = lead.numel()
        h = torch.where(init.unsqueeze(-1), torch.zeros_like(h), h)
        live = torch.ones(*lead, n, dtype=torch.bool, device=feat.device) if live is None else live
        sensed = mask[live].any(0)  # [S']: a token some live agent has (the segments always)
        width = int(sensed.nonzero().max()) + 1 if bool(sensed.any()) else self.n_segment_tokens
        feat, mask, slot = feat[..., :width, :], mask[..., :width], slot[..., :width]
        rows = live.reshape(-1).nonzero().squeeze(-1)  # live (world, agent) pairs, world-major
        world, me = rows // n, rows % n
        feat_w, mask_w, live_w = feat.reshape(w, n, *feat.shape[-2:]), mask.reshape(w, n, -1), live.reshape(w, n)
        feat_me, mask_me = feat_w.flatten(0, 1)[rows].unsqueeze(1), mask_w.flatten(0, 1)[rows].unsqueeze(1)
        slot_w = slot.reshape(w, n, -1)
        slot_me, slot_send = slot_w.flatten(0, 1)[rows].unsqueeze(1), slot_w[world]
        h_me = h.reshape(w * n, hidden)[rows].unsqueeze(1)  # [R, 1, hidden]: one receiver per row
        feat_send, mask_send = feat_w[world], mask_w[world]  # [R, N_send, width, enc], [R, N_send, width]
        request = self.make_request(feat_me, h_me, w * n * self.request.out_features, slot_me)  # [R, 1, request_dim]
        reply = self.respond(feat_send, mask_send, request)  # [R, 1, N_send, response_dim]
        cand = self.candidates(live_w, torch.Size([w]))[world, me].unsqueeze(1)  # [R, 1, N_send]
        link = self.links(feat_send, mask_send, request, cand, slot_send)
        msg = self.messages(reply, link, w * n * n * reply.shape[-1])
        q, h_new = self.receive(feat_me, mask_me, msg, link, h_me, slot_me)

        def full(x: Tensor) -> Tensor:  # rows [R, 1, ...] -> [*, N, ...], 0 where not live
            x = x.squeeze(1)
            return x.new_zeros(w * n, *x.shape[1:]).index_copy(0, rows, x).view(*lead, n, *x.shape[1:])
        h_out = h.reshape(w * n, hidden).index_copy(0, rows, h_new.squeeze(1)).view_as(h)
        return {"q": full(q), "h": h_out, "h_in": h, "request": full(request), "reply": full(reply),
                "link": full(link), "cand": full(cand), "msg": full(msg)}

    def step(self, agents, h: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        """agents [*, N], h [*, N, hidden], is_init [*] / [*, 1] / [*, N] -> (Q [*, N, A], h_new)."""
        feat, mask, slot = self.features(agents)
        out = self._comm_step(feat, mask, slot, h, AgentNet._agent_mask(is_init, feat.shape[:-2]), agent_masks(agents))
        return out["q"], out["h"]

    def sequence_parts(self, agents, h0: Tensor, is_init: Tensor) -> dict[str, Tensor]:
        """agents [*, T, N] -> every per-step quantity stacked on dim -3 of the agent dim (``q`` [*, T, N, A],
        ``link`` [*, T, N, N], ...), plus ``feat``, ``mask``, ``slot`` (compact tokens, [*, T, N, S', ...]) and
        ``h_last``. Features are computed for all steps at once; the recurrence (requests read h) loops over
        T. Rows of agents that are not live hold 0 (``feat``, ``request``, ``reply``, ``q``), not that agent's
        values, and their ``mask`` / ``slot`` may lack entities: a consumer masks them by ``cand`` or
        liveness, as every one here does."""
        feat, mask, slot = self.features(agents)  # [*, T, N, S', enc]
        t_dim = feat.dim() - 4
        init = AgentNet._agent_mask(is_init, feat.shape[:-2])
        live = agent_masks(agents)
        h, outs = h0, []
        lives = [None] * feat.shape[t_dim] if live is None else live.unbind(t_dim)
        for f_t, m_t, s_t, i_t, l_t in zip(feat.unbind(t_dim), mask.unbind(t_dim), slot.unbind(t_dim),
                                           init.unbind(t_dim), lives):
            o = self._comm_step(f_t, m_t, s_t, h, i_t, l_t)
            h = o["h"]
            outs.append(o)
        parts = {k: torch.stack([o[k] for o in outs], t_dim) for k in outs[0]}
        parts.update(feat=feat, mask=mask, slot=slot, h_last=h)
        return parts

    def sequence(self, agents, h0: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        parts = self.sequence_parts(agents, h0, is_init)
        return parts["q"], parts["h_last"]
