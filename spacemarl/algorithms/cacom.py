"""CACOM (Li and Zhang 2024, "Context-aware Communication for Multi-agent Reinforcement Learning";
LXXXXR/CACOM) on the QMIX machinery (:mod:`spacemarl.algorithms.value_decomposition`).

Agent, per agent i at step t (one network shared by the agents of the one group; ``cacom_agent.py``
CACOM_Agent, our own code, batched over worlds, agents and agent pairs):
  tokens   x_is = W_s o_i^s (one encoder per observation segment s, ``algorithm.obs_segments``), and with
           ``info_mode=graph`` one token per entity of the graph, W_type(e) x_ie, that agent i senses
           (``edge_mask``); the rest are no token (zero, no key)
  feat     f_i = x_i + SelfAttn(x_i),  f_i += FF(f_i)                        (pre_comm)
  stage 1  request r_i = LSQ_req(W_r [h_i(t-1), flat(f_i)])    broadcast: the coarse, context message
  stage 2  reply j -> i: m_ji = FF(Attn(query W_q r_i, keys/values W_kv f_j))  personalised (comm_response)
  gate     keep_ji = softmax(W_g [<W_gq r_i, W_gk f_js>]_s)[0] > 0.5      (ExpGate, no gradient when acting)
  receive  z_i = SelfAttn([f_i, LSQ_res(m_ji) for kept links j])       (after_comm; residual on f_i)
           h_i(t) = GRU(W_z flat(z_i), h_i(t-1)),  Q_i(t) = W_o h_i(t)
Links: every ordered pair of distinct agents is a candidate link, as in the original (its agents reply
to all n_agents - 1 others; only the learned gate prunes), not the env's sensing edges. An agent that is
not live (``valid & active``: acting this step, not finished) sends no message and receives none, is no
entity token of another agent, keeps its GRU state, and contributes Q = 0 to the mixer (as in QMIX).
So only live agents' rows are computed (their features, communication steps and prediction loss; about
45 % of the rows in the async env), and the outputs are 0 elsewhere.
Tokens are compact (:mod:`spacemarl.models.cacom_agent`): a row holds its segments and the entities it
senses, padded to the most a live agent senses (per step, after the last column one has), and they are
scattered back where a layer reads tokens by position.
Before ``start_train_gate`` frames every candidate link is kept (the learner's ``all_through``).

Losses (``cacom_learner.py``): the QMIX TD loss (double Q, hard target copies every 200 episodes) plus
``pred_weight`` x the auxiliary loss: from its own features and each sender's message, a receiver predicts
that sender's Q-values (MSE to the detached Q, ``calculate_aux_loss``). Every ``train_gate_interval`` frames
the gate takes one step of its own optimiser: for a random sender k per world and step, the receivers'
greedy value with all of k's replies on minus with them off (``cal_gate_labels``) labels the link
"prune" when it is <= ``cut_off_threshold`` (all "keep" before ``start_train_gate``); cross-entropy.

Reported: ``comm_frequency`` = kept links / (N (N - 1) x steps) on the training batch (SPEC 7's f_comm
denominator; the env's own ``comm_frequency`` metric counts its sensing graph, not CACOM's links), and
``gate_keep_rate`` = kept / candidate (live) links.
Not modelled: SMAC's available-action masks (our actions are always available); the original's acting
and target passes use the gate before ``start_train_gate`` too and its target gate is never updated
(``cacom_learner.py`` ``_update_targets`` copies only the agent): here the gate is open everywhere before
``start_train_gate`` and the target's gate is copied with the target agent.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import torch
from tensordict import TensorDict
from torch import Tensor, nn
from torch.nn import functional as F

from spacemarl.algorithms import register_algorithm
from spacemarl.algorithms.value_decomposition import HyperQMixer, ValueDecomposition
from spacemarl.errors import ConfigError, check_choice, check_range
from spacemarl.models.cacom_agent import GRAPH_TOKENS, CACOMAgent, LSQQuantiser  # noqa: F401
from spacemarl.training.offpolicy import OffPolicyAlgorithm, OffPolicyConfig
from spacemarl.training.ppo_update import masked_mean

OPTIMIZERS = ("rmsprop", "adam")


@dataclass
class CACOMConfig(OffPolicyConfig):
    """CACOM. Sources: ``B.3`` thesis Table B.3; ``cc`` LXXXXR/CACOM src/config/algs/cacom.yaml; ``ex`` its
    src/config/exp/*.yaml; ``pd`` its src/config/default.yaml (pymarl); ``ag`` src/modules/agents/
    cacom_agent.py. The recurrent hidden size is ``model.hidden`` (B.3 hidden layer size 64; pd rnn_hidden_dim)."""

    name: str = "cacom"
    lr: float = 5e-4  # pd: lr
    optimizer: str = "rmsprop"  # cacom_learner.py: RMSprop (alpha pd optim_alpha, eps pd optim_eps = adam_eps)
    rmsprop_alpha: float = 0.99  # pd: optim_alpha
    adam_eps: float = 1e-5  # pd: optim_eps (the eps of whichever optimiser)
    weight_decay: float = 0.0  # pymarl: no weight decay
    gamma: float = 0.99  # pd: gamma
    max_grad_norm: float = 10.0  # pd: grad_norm_clip
    buffer_episodes: int = 5000  # cc: buffer_size
    batch_episodes: int = 32  # pd: batch_size
    warmup_episodes: int = 32  # pymarl trains once the buffer can sample batch_size episodes
    epsilon_start: float = 1.0  # cc: epsilon_start
    epsilon_end: float = 0.05  # cc: epsilon_finish
    epsilon_anneal_frames: int = 50_000  # cc: epsilon_anneal_time
    train_interval_episodes: int = 1  # pymarl: one train step per collected episode
    target_update: str = "hard"  # cc: target_update_interval (a copy every 200 episodes)
    hard_update_interval_episodes: int = 200  # cc: target_update_interval
    double_q: bool = True  # cc: double_q
    reward_normalization: bool = False  # cacom_learner.py trains on the raw batch rewards
    feature_normalization: bool = False  # ag: raw features into the segment encoders (not read)
    mixer_embed: int = 32  # cc: mixing_embed_dim
    hypernet_hidden: int = 64  # cc: hypernet_embed, hypernet_layers 2
    encode_dim: int = 8  # B.3 encoder dimension (ex: encode_dim)
    request_dim: int = 10  # B.3 request dimension (ex: request_dim)
    response_dim: int = 20  # B.3 response dimension (ex: response_dim)
    nn_hidden_multi: int = 4  # cc: nn_hidden_multi (feed-forward width = 4 x encode_dim)
    discrete_bits: int = 2  # cc: discrete_bits (LSQ levels -1, 0, 1 times the step size); 0: no quantiser
    pred_weight: float = 0.1  # cc: pred_weight (auxiliary Q-prediction loss)
    start_train_gate: int = 200_000  # cc: start_train_gate (frames; ex: 1M on corridor); all links before
    train_gate_interval: int = 10_000  # cc: train_gate_intervel (frames between gate steps)
    gate_lr: float = 1e-4  # cc: gate_lr
    cut_off_threshold: float = 0.0  # cc: cut_off_threshold (prune when the link gains at most this)
    # "count x length,..." (ex: obs_segs); "" = the whole observation is one segment. B.3's 3-agent
    # segments <1x4, 4x2, 1x6> describe the original env's observation, not ours.
    obs_segments: str = ""
    # Table B.3 values that no code path of LXXXXR/CACOM reads (cacom_agent.py, cacom_controller.py,
    # cacom_learner.py; cc carries them over): kept for the record, a changed value is a ConfigError.
    attention_dim: int = 32  # B.3 attention dim (cc: attention_dim)
    mi_loss_weight: float = 0.001  # B.3 mi loss weight (cc: mi_loss_weight)
    entropy_loss_weight: float = 0.01  # B.3 entropy loss weight (cc: entropy_loss_weight)


UNREAD = ("attention_dim", "mi_loss_weight", "entropy_loss_weight")


def _segments_syntax_ok(spec: str) -> bool:
    parts = [p.lower().split("x") for p in spec.split(",")]
    return all(len(p) == 2 and all(v.strip().isdigit() and int(v) >= 1 for v in p) for p in parts)


def parse_segments(spec: str, obs_dim: int) -> list[tuple[int, int]]:
    """``"1x4,1x2"`` -> [(1, 4), (1, 2)]; "" -> [(1, obs_dim)]; they must tile the observation."""
    if not spec.strip():
        return [(1, obs_dim)]
    try:
        segs = [tuple(int(v) for v in part.lower().split("x")) for part in spec.split(",")]
        if any(len(s) != 2 or min(s) < 1 for s in segs):
            raise ValueError
    except ValueError:
        raise ConfigError(f"algorithm.obs_segments={spec!r} is not valid; write 'count x length' pairs such as "
                          "'1x4,1x2' (or '' for one segment)") from None
    total = sum(c * n for c, n in segs)
    if total != obs_dim:
        raise ConfigError(f"algorithm.obs_segments={spec!r} covers {total} values, the observation has {obs_dim}")
    return segs  # type: ignore[return-value]


@register_algorithm("cacom", CACOMConfig)
class CACOM(ValueDecomposition):
    """One :class:`CACOMAgent` for the env's one agent group, QMIX's mixer (``HyperQMixer``), the agent
    and mixer on one optimiser, the gate on its own (``gate_lr``)."""

    @classmethod
    def validate(cls, cfg: Any) -> None:
        OffPolicyAlgorithm.validate(cfg)
        a = cfg.algorithm
        for key in ("encode_dim", "request_dim", "response_dim", "nn_hidden_multi", "mixer_embed", "hypernet_hidden",
                    "train_gate_interval"):
            check_range(f"algorithm.{key}", getattr(a, key), 1)
        check_range("algorithm.start_train_gate", a.start_train_gate, 0)
        check_range("algorithm.pred_weight", a.pred_weight, 0.0)
        check_range("algorithm.gate_lr", a.gate_lr, 0.0, 1.0, low_inclusive=False)
        check_range("algorithm.rmsprop_alpha", a.rmsprop_alpha, 0.0, 1.0)
        check_choice("algorithm.optimizer", a.optimizer, OPTIMIZERS)
        if a.discrete_bits == 1 or a.discrete_bits < 0:
            raise ConfigError(f"algorithm.discrete_bits={a.discrete_bits} is not valid; 0 (no quantiser) or >= 2 "
                              "(a symmetric quantiser with 1 bit has the single level 0)")
        if a.feature_normalization:
            raise ConfigError("algorithm.feature_normalization=true is not read by algorithm=cacom (its segment "
                              "encoders read the raw observation); valid: false")
        if not cfg.model.recurrent:
            raise ConfigError("algorithm=cacom has GRU agents (cacom_agent.py actor_rnn); set model.recurrent=true")
        defaults = {f.name: f.default for f in fields(CACOMConfig)}
        for key in UNREAD:
            if getattr(a, key) != defaults[key]:
                raise ConfigError(f"algorithm.{key}={getattr(a, key)} is not read: LXXXXR/CACOM's code never uses "
                                  f"it (Table B.3 lists it); valid: {defaults[key]}")
        if a.obs_segments:  # the syntax here; that the segments tile the observation, once the env is known (build)
            parse_segments(a.obs_segments, -1) if not _segments_syntax_ok(a.obs_segments) else None

    def build(self, env: Any) -> None:
        a, m = self.a, self.cfg.model
        if len(self.groups) != 1:
            raise ConfigError(f"algorithm=cacom needs one agent group (its agents talk to each other), the env has "
                              f"{self.groups}; use groups=single")
        g = self.groups[0]
        spec = env.observation_spec
        graph = (g, "node_features") in spec.keys(True)
        self.stored_obs_keys = ("observation", *GRAPH_TOKENS) if graph else ("observation",)
        agent = CACOMAgent(self.obs_dims[g], self.n_actions[g], self.n_agents[g], m.hidden,
                           parse_segments(a.obs_segments, self.obs_dims[g]), a.encode_dim, a.request_dim,
                           a.response_dim, a.nn_hidden_multi, a.discrete_bits,
                           spec[g, "node_features"].shape[-1] if graph else 0,
                           int(spec[g, "node_type"].space.n) if graph else 0,
                           spec[g, "node_features"].shape[-2] if graph else 0)
        self.online["q"] = nn.ModuleDict({g: agent})
        n_total = self.n_agents[g]
        self.online["mixer"] = HyperQMixer(n_total * self.obs_dims[g], n_total, a.mixer_embed, a.hypernet_hidden)
        gate = {id(p) for p in agent.gate_parameters()}
        self.main_params = [p for p in self.online.parameters() if id(p) not in gate]
        self.optimizer = self._optimiser(self.main_params, a.lr)
        self.gate_optimizer = self._optimiser(agent.gate_parameters(), a.gate_lr)
        self.gate_gen = torch.Generator(device=self.device).manual_seed(self.cfg.seed + 5)
        self.gate_trained_at: int | None = None  # frames at the last gate step (None: never, so the first is due)
        self._parts: dict[str, dict[str, Tensor]] = {}

    def _optimiser(self, params, lr: float) -> torch.optim.Optimizer:
        a = self.a
        if a.optimizer == "rmsprop":
            return torch.optim.RMSprop(list(params), lr=lr, alpha=a.rmsprop_alpha, eps=a.adam_eps,
                                       weight_decay=a.weight_decay)
        return torch.optim.Adam(list(params), lr=lr, eps=a.adam_eps, weight_decay=a.weight_decay)

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"optimizer": self.optimizer, "gate": self.gate_optimizer}

    def _agent(self, which: str) -> CACOMAgent:
        return getattr(self, which)["q"][self.groups[0]]

    def _sync_gate(self) -> None:
        """The gate opens every link until ``start_train_gate`` frames (online and target nets)."""
        open_ = self.frames < self.a.start_train_gate
        for which in ("online", "target"):
            self._agent(which).gate_open.fill_(open_)

    def collection_policy(self):
        self._sync_gate()
        return super().collection_policy()

    def eval_policy(self):
        self._sync_gate()
        return super().eval_policy()

    def agent_values(self, which: str, g: str, gd: TensorDict, is_init: Tensor) -> Tensor:
        net = self._agent(which)
        parts = net.sequence_parts(gd, net.initial_state(gd.batch_size[0], gd.batch_size[-1]), is_init)
        self._parts[which] = parts
        return parts["q"]

    def train_step(self, batch: TensorDict) -> dict[str, Tensor]:
        a = self.a
        self._sync_gate()
        loss_td, q_tot = self.td_loss(batch)
        parts = self._parts.pop("online")
        self._parts.clear()
        net = self._agent("online")
        loss_pred = self.prediction_loss(net, parts)
        loss = loss_td + a.pred_weight * loss_pred
        grad = self.optimize(loss, self.optimizer, self.main_params, "TD")
        n = net.n_agents
        kept, cand = parts["link"].sum(), parts["cand"].sum()
        steps = parts["link"].shape[0] * parts["link"].shape[1]
        stats = {"loss_td": loss_td.detach(), "loss_pred": loss_pred.detach(), "q_tot": q_tot.mean(),
                 "grad_norm": grad,
                 "comm_frequency": kept / max(1, n * (n - 1) * steps),
                 "gate_keep_rate": kept / cand.clamp_min(1)}
        if self.gate_trained_at is None or self.frames - self.gate_trained_at >= a.train_gate_interval:
            self.gate_trained_at = self.frames
            gate_loss = self.gate_step(batch)
            if gate_loss is not None:
                stats["loss_gate"] = gate_loss
        return stats

    @staticmethod
    def prediction_loss(net: CACOMAgent, parts: dict[str, Tensor]) -> Tensor:
        """calculate_aux_loss: the mean over (receiver, live sender) pairs of (predicted - detached Q)^2,
        computed for the receivers that have a live sender only (each a row [N_send, A])."""
        recv = parts["cand"].any(-1).nonzero(as_tuple=True)  # (episode, step, receiver)
        pred = net.predict_others(*(parts[k][recv] for k in ("feat", "mask", "msg", "link")))
        pairs = parts["cand"][recv].unsqueeze(-1).expand_as(pred)  # every live sender but the receiver
        if not bool(pairs.any()):
            return pred.sum() * 0.0
        target_q = parts["q"].detach()[recv[:2]]  # [R, N_send, A]: the senders' Q at the receiver's step
        return masked_mean((pred - target_q) ** 2, pairs)

    def gate_labels(self, net: CACOMAgent, parts: dict[str, Tensor], sender: Tensor) -> tuple[Tensor, Tensor]:
        """cal_gate_labels: for sender k [E, T], (labels [E, T, N_recv] (1 = prune), where they count [E, T, N_recv]).
        The receivers' Q with every reply of k kept vs none, from the same features, requests and GRU inputs."""
        n = net.n_agents
        onehot = F.one_hot(sender, n).to(torch.bool).unsqueeze(-2)  # [E, T, 1, N_send]
        cand, link = parts["cand"], parts["link"]
        on = torch.where(onehot, cand, link)
        off = link & ~onehot
        feat, mask, slot, h_in = parts["feat"], parts["mask"], parts["slot"], parts["h_in"]
        q_on, _ = net.receive(feat, mask, net.messages(parts["reply"], on), on, h_in, slot)
        q_off, _ = net.receive(feat, mask, net.messages(parts["reply"], off), off, h_in, slot)
        gain = q_on.max(-1).values - q_off.max(-1).values  # [E, T, N_recv]
        counts = (cand & onehot).any(-1)  # live receivers other than k, k live
        if bool(net.gate_open):
            return torch.zeros_like(counts, dtype=torch.long), counts
        return (gain <= self.a.cut_off_threshold).long(), counts

    def gate_step(self, batch: TensorDict) -> Tensor | None:
        """One step of the gate's optimiser (module docstring); None when no link counts (N = 1)."""
        g = self.groups[0]
        gd, net = batch.get(g), self._agent("online")
        with torch.no_grad():
            parts = net.sequence_parts(gd, net.initial_state(gd.batch_size[0], gd.batch_size[-1]), batch.get("is_init"))
            e, t = parts["q"].shape[:2]
            # a random sender per world and step (the original: one random.randrange per step)
            sender = torch.randint(0, net.n_agents, (e, t), generator=self.gate_gen, device=self.device)
            labels, counts = self.gate_labels(net, parts, sender)
        if not bool(counts.any()):
            return None
        logits = net.gate(parts["feat"], parts["mask"], parts["request"], parts["slot"])  # [E, T, N_recv, N_send, 2]
        logits = logits.gather(-2, sender[:, :, None, None, None].expand(e, t, net.n_agents, 1, 2)).squeeze(-2)
        ce = F.cross_entropy(logits[counts], labels[counts])
        self.optimize(ce, self.gate_optimizer, net.gate_parameters(), "gate")
        return ce.detach()

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["rng"]["gate"] = self.gate_gen.get_state()
        state["counters"]["gate_trained_at"] = self.gate_trained_at
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.gate_gen.set_state(state["rng"]["gate"])
        self.gate_trained_at = state["counters"]["gate_trained_at"]
