"""MAAC, Actor-Attention-Critic (Iqbal & Sha 2019): discrete soft actor-critic per agent with an
attention critic (thesis chapter 4 baseline, Tables 4.2 and 4.3).

Networks (shariqiqbal2810/MAAC ``utils/critics.py`` AttentionCritic, ``utils/policies.py``), one per
agent group (MAAC's per-class networks: ``rovers`` and ``towers`` on Rover-Tower; ``agents`` elsewhere),
shared by the group's agents; every network is feed-forward on the current step (MAAC's are MLPs):
  pi_g(o_i)          actor: MLP (hidden, hidden) -> logits of the group's actions
  e_i = f_g(o_i, a_i)   state-action encoder; s_i = h_g(o_i) state encoder (Linear + LeakyReLU)
  per head m (4):  k_j = W_k^m e_j, v_j = LeakyReLU(W_v^m e_j), q_i = W_q^m s_i   (shared by all groups)
                   x_i^m = sum_{j != i, j live} softmax_j(q_i . k_j / sqrt(d)) v_j   (0 when no j is live)
  Q_g(o, a)_i(.)     MLP([s_i, x_i^1..x_i^4]) -> a value for each of agent i's actions
Updates, every ``steps_per_update`` collected env steps ``num_updates`` gradient steps (main.py), each on
``batch_transitions`` transitions: every step of ceil(batch / T) sampled whole episodes (MAAC draws
transitions uniformly: the same count, correlated within an episode; the networks being feed-forward,
only the next live step of each agent is needed beside the current one):
  rewards  r_i(t): the standardised reward (``reward_normalization``, MAAC's buffer ``norm_rews``) over the
           rewards agents receive: in an async env only at decisions, or, with rewards between decisions
           (``between_decisions=accumulate``), those too, added to the earlier decision (the semi-MDP reward).
  critic   y_i(t) = r_i(t) + gamma Q^target_i(t', a'(t')) - log pi^target_i(a'_i(t')) / reward_scale, a'
           sampled from the target actors (attention_sac.py ``update_critic``: the entropy term is not
           discounted), t' = agent i's next live step (t + 1 in a sync env; the next decision in an async
           one, gamma per decision as SPEC 7). Loss: mean over live agent-steps of (Q_i(t, a_i) - y_i)^2
           + ``attend_reg`` * sum over heads of the mean squared attention logit (MAAC's regulariser).
  actors   a ~ pi for every agent; A_i = Q_i(a_i) - sum_b pi_i(b) Q_i(b), the counterfactual baseline (the
           others' sampled actions kept; Q_i has one output per own action and agent i's action enters only
           the others' keys and values, so one critic pass gives every Q_i(b)); loss = mean over live agent-steps
           of log pi_i(a_i) (log pi_i(a_i) / reward_scale - A_i), the bracket detached,
           + 1e-3 mean logit^2 (attention_sac.py ``update_policies``); the critic is frozen.
  targets  Polyak with tau on the critic and the actors after every gradient step.
Where no next live step exists: an agent that is finished (``valid`` false at the end) or an episode that
terminated has y = r; an episode cut by the time limit has no target there (the step leaves the loss).
Live = ``valid & active``: only live agent-steps enter a loss, and an agent that is not live is no key
and no value in the attention. Exploration samples the actor (``explore="gumbel"``: a Gumbel-max sample
is a sample of softmax(logits)) with epsilon 0, as MAAC's ``step(explore=True)``; evaluation takes the argmax.

Left out from MAAC: the BatchNorm1d(affine=False) on every network's input (``norm_in``; its batch
statistics would make an action depend on the rest of the batch); ``feature_normalization`` (LayerNorm)
is the platform's input normalisation instead, off by default. The actor MLP is the platform's (ReLU,
orthogonal init) rather than MAAC's LeakyReLU one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import Tensor, nn

from spacemarl.algorithms import register_algorithm
from spacemarl.errors import ConfigError, check_range
from spacemarl.training.decisions import at_next_decision
from spacemarl.training.offpolicy import FeatureNormMLP, OffPolicyAlgorithm, OffPolicyConfig
from spacemarl.training.policy import sample_categorical
from spacemarl.training.ppo_update import masked_mean
from spacemarl.training.replay import EpisodeReplay


@dataclass
class MAACConfig(OffPolicyConfig):
    """MAAC's hyperparameters; each default's source in shariqiqbal2810/MAAC is named beside it.

    Inherited and not read: ``batch_episodes`` and ``buffer_episodes`` (sized from ``batch_transitions``
    and ``buffer_transitions``), ``train_interval_episodes`` (``steps_per_update`` replaces it) and
    ``double_q``. ``max_grad_norm`` clips the critic, ``policy_max_grad_norm`` each actor."""

    name: str = "maac"
    lr: float = 1e-3  # main.py --pi_lr 0.001 (the actors' Adam)
    q_lr: float = 1e-3  # main.py --q_lr 0.001 (the critic's Adam)
    adam_eps: float = 1e-8  # attention_sac.py / agents.py: torch Adam's default eps
    weight_decay: float = 0.0  # agents.py: the actors' Adam has none
    critic_weight_decay: float = 1e-3  # attention_sac.py: Adam(critic, weight_decay=1e-3)
    gamma: float = 0.99  # main.py --gamma 0.99
    polyak_tau: float = 1e-3  # main.py --tau 0.001 (soft_update of the critic and the actors)
    target_update: str = "polyak"  # attention_sac.py update_all_targets: soft updates
    reward_scale: float = 100.0  # main.py --reward_scale 100 (entropy weight 1 / reward_scale)
    attend_heads: int = 4  # main.py --attend_heads 4
    # critics.py: attend_mag_reg = 1e-3 * sum over heads of mean(logit^2)
    attend_reg: float = 1e-3
    policy_reg: float = 1e-3  # attention_sac.py: pol_loss += 1e-3 * mean(logits^2)
    max_grad_norm: float = 10.0  # attention_sac.py: critic clip 10 * n_agents on the agents' summed loss (ours: mean)
    policy_max_grad_norm: float = 0.5  # attention_sac.py: clip_grad_norm(policy, 0.5)
    batch_transitions: int = 1024  # main.py --batch_size 1024
    buffer_transitions: int = 1_000_000  # main.py --buffer_length 1e6
    steps_per_update: int = 100  # main.py --steps_per_update 100 (env steps, summed over worlds)
    num_updates: int = 4  # main.py --num_updates 4 (gradient steps per update cycle)
    # main.py: the policy acts from the first step and training starts once the buffer holds a batch
    warmup_episodes: int = 0
    epsilon_start: float = 0.0  # main.py: exploration is sampling pi (step(explore=True)), no epsilon
    epsilon_end: float = 0.0
    reward_normalization: bool = True  # buffer.py sample(norm_rews=True): rewards standardised by the buffer's
    # critics.py / policies.py norm_in=True is a BatchNorm, left out (module docstring); LayerNorm off
    feature_normalization: bool = False


class AttentionCritic(nn.Module):
    """MAAC's attention critic over every group's agents: per-group encoders and Q heads, shared
    key / selector / value extractors. ``forward`` returns each group's Q of every own action."""

    def __init__(self, obs_dims: dict[str, int], n_actions: dict[str, int], hidden: int, heads: int):
        super().__init__()
        if hidden % heads:
            raise ConfigError(f"model.hidden={hidden} must be divisible by algorithm.attend_heads={heads} (MAAC)")
        self.groups, self.heads, self.d = list(obs_dims), heads, hidden // heads
        self.sa_encoder = nn.ModuleDict({g: nn.Sequential(nn.Linear(obs_dims[g] + n_actions[g], hidden), nn.LeakyReLU())
                                         for g in self.groups})
        self.s_encoder = nn.ModuleDict({g: nn.Sequential(nn.Linear(obs_dims[g], hidden), nn.LeakyReLU())
                                        for g in self.groups})
        self.q_head = nn.ModuleDict({g: nn.Sequential(nn.Linear(2 * hidden, hidden), nn.LeakyReLU(),
                                                      nn.Linear(hidden, n_actions[g])) for g in self.groups})
        # all heads in one matrix: head m is output block m (MAAC's per-head Linear(hidden, hidden / heads))
        self.key = nn.Linear(hidden, hidden, bias=False)
        self.selector = nn.Linear(hidden, hidden, bias=False)
        self.value = nn.Sequential(nn.Linear(hidden, hidden), nn.LeakyReLU())

    def _split(self, x: Tensor) -> Tensor:
        """[*, N, hidden] -> [*, heads, N, d]."""
        return x.view(*x.shape[:-1], self.heads, self.d).transpose(-3, -2)

    def forward(self, obs: dict[str, Tensor], actions: dict[str, Tensor], live: dict[str, Tensor]
                ) -> tuple[dict[str, Tensor], Tensor, Tensor]:
        """obs [*, N_g, D_g], one-hot actions [*, N_g, A_g], live [*, N_g] per group ->
        (Q [*, N_g, A_g] per group, attention logits [*, heads, N, N] before scaling, allowed [*, N, N]:
        query i may attend key j), N = every group's agents in group order."""
        sa = torch.cat([self.sa_encoder[g](torch.cat([obs[g], actions[g]], -1)) for g in self.groups], -2)
        s = torch.cat([self.s_encoder[g](obs[g]) for g in self.groups], -2)
        alive = torch.cat([live[g] for g in self.groups], -1)
        n = alive.shape[-1]
        eye = torch.eye(n, dtype=torch.bool, device=alive.device)
        allowed = alive.unsqueeze(-2) & ~eye  # [*, N, N]
        logits = self._split(self.selector(s)) @ self._split(self.key(sa)).transpose(-1, -2)  # [*, heads, N, N]
        mask = allowed.unsqueeze(-3)
        att = torch.softmax((logits / math.sqrt(self.d)).masked_fill(~mask, -1e9), -1) * mask  # no key: all 0
        x = (att @ self._split(self.value(sa))).transpose(-3, -2).reshape(s.shape)  # [*, N, hidden]
        inp = torch.cat([s, x], -1)
        out, start = {}, 0
        for g in self.groups:
            k = obs[g].shape[-2]
            out[g] = self.q_head[g](inp[..., start:start + k, :])
            start += k
        return out, logits, allowed


@register_algorithm("maac", MAACConfig)
class MAAC(OffPolicyAlgorithm):
    """Per-group actors and one attention critic (module docstring); an Adam per actor and one for the critic."""

    explore = "gumbel"  # a sample of softmax(logits); epsilon 0 by default
    bootstraps_at_decisions = True  # each agent's target is at its own next decision (SPEC 7)

    def __init__(self, cfg: Any, env: Any, device: torch.device):
        super().__init__(cfg, env, device)
        a = self.a
        self.horizon = int(env.steps_per_episode)
        self.last_entropy: dict[str, Tensor] = {}  # each actor's policy entropy in the last actor loss
        self.buffer = EpisodeReplay(math.ceil(a.buffer_transitions / self.horizon),
                                    math.ceil(a.batch_transitions / self.horizon), seed=cfg.seed + 3, device=device)

    @classmethod
    def validate(cls, cfg: Any) -> None:
        super().validate(cfg)
        a = cfg.algorithm
        for key in ("reward_scale", "q_lr", "policy_max_grad_norm", "max_grad_norm"):
            check_range(f"algorithm.{key}", getattr(a, key), 0.0, low_inclusive=False)
        for key in ("attend_reg", "policy_reg", "critic_weight_decay"):
            check_range(f"algorithm.{key}", getattr(a, key), 0.0)
        for key in ("attend_heads", "batch_transitions", "buffer_transitions", "steps_per_update", "num_updates"):
            check_range(f"algorithm.{key}", getattr(a, key), 1)
        if cfg.model.hidden % a.attend_heads:
            raise ConfigError(f"model.hidden={cfg.model.hidden} must be divisible by algorithm.attend_heads="
                              f"{a.attend_heads} (MAAC)")
        if cfg.model.recurrent:
            raise ConfigError("algorithm=maac is feed-forward (MAAC's MLPs); set model.recurrent=false")

    def build(self, env: Any) -> None:
        a, m = self.a, self.cfg.model
        self.online["actor"] = nn.ModuleDict({g: FeatureNormMLP(self.obs_dims[g], self.n_actions[g], m.hidden, False,
                                                                a.feature_normalization) for g in self.groups})
        self.online["critic"] = AttentionCritic(self.obs_dims, self.n_actions, m.hidden, a.attend_heads)
        self.actor_optimizers = {g: self.adam(self.online["actor"][g].parameters()) for g in self.groups}
        self.critic_optimizer = torch.optim.Adam(self.online["critic"].parameters(), lr=a.q_lr, eps=a.adam_eps,
                                                 weight_decay=a.critic_weight_decay)

    def acting_nets(self, which: nn.ModuleDict) -> dict[str, nn.Module]:
        return dict(which["actor"])

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"critic": self.critic_optimizer, **{f"actor_{g}": o for g, o in self.actor_optimizers.items()}}

    def updates_due(self, episodes: int, steps: int) -> int:
        """``num_updates`` per ``steps_per_update`` env steps crossed (main.py), once the buffer holds a batch."""
        if len(self.buffer) * steps < self.a.batch_transitions:
            return 0
        spu = self.a.steps_per_update
        return self.a.num_updates * (self.frames // spu - (self.frames - episodes * steps) // spu)

    # ---------------------------------------------------------------- the update
    def _inputs(self, batch: TensorDict) -> tuple[dict[str, Tensor], dict[str, Tensor], dict[str, Tensor]]:
        """Per group: observations [E, T, N, D], one-hot buffer actions [E, T, N, A], live masks [E, T, N]."""
        obs, acts, live = {}, {}, {}
        for g in self.groups:
            gd = batch.get(g)
            obs[g] = gd.get("observation")
            acts[g] = F.one_hot(gd.get("action"), self.n_actions[g]).to(obs[g].dtype)
            live[g] = gd.get("valid") & gd.get("active")
        return obs, acts, live

    def _sample(self, which: nn.ModuleDict, obs: dict[str, Tensor]
                ) -> tuple[dict[str, Tensor], dict[str, Tensor], dict[str, Tensor]]:
        """Per group ``which``'s actors' logits [E, T, N, A], sampled actions [E, T, N] and their one-hots."""
        logits = {g: self._logits(which["actor"][g], obs[g]) for g in self.groups}
        idx = {g: sample_categorical(logits[g].detach(), self.explore_gen) for g in self.groups}
        return logits, idx, {g: F.one_hot(idx[g], self.n_actions[g]).to(logits[g].dtype) for g in self.groups}

    @staticmethod
    def _logits(actor: nn.Module, obs: Tensor) -> Tensor:
        """A feed-forward actor's logits on observations [*, N, D] (its recurrent-API state is unused)."""
        lead = obs.shape[:-2]
        h = actor.initial_state(lead, obs.shape[-2], device=obs.device)
        return actor.step({"observation": obs}, h, torch.zeros(lead, dtype=torch.bool, device=obs.device))[0]

    @torch.no_grad()
    def targets(self, batch: TensorDict) -> tuple[Tensor, Tensor]:
        """(y [E, T, N], has_target [E, T, N]) over every group's agents, groups in order (module docstring)."""
        a = self.a
        obs, _, live = self._inputs(batch)
        logits, idx, onehot = self._sample(self.target, obs)
        q_t, _, _ = self.target["critic"](obs, onehot, live)
        q_next = torch.cat([q_t[g].gather(-1, idx[g].unsqueeze(-1)).squeeze(-1) for g in self.groups], -1)
        logp_next = torch.cat([torch.log_softmax(logits[g], -1).gather(-1, idx[g].unsqueeze(-1)).squeeze(-1)
                               for g in self.groups], -1)
        alive = torch.cat([live[g] for g in self.groups], -1)
        valid = torch.cat([batch.get(g).get("valid") for g in self.groups], -1)
        # MAAC: y = r + gamma Q'(t') - log pi'(a'(t')) / reward_scale, the entropy term undiscounted
        future, has_next, has_target = at_next_decision(a.gamma * q_next - logp_next / a.reward_scale, alive, batch,
                                                        valid)
        r = torch.cat([self.decision_rewards(batch.get(g), g) for g in self.groups], -1)
        return r + has_next.to(r.dtype) * future, has_target

    def critic_loss(self, batch: TensorDict) -> tuple[Tensor, dict[str, Tensor]]:
        """Mean squared soft TD error over live agent-steps with a target, plus the attention regulariser."""
        obs, acts, live = self._inputs(batch)
        q_all, logits, allowed = self.online["critic"](obs, acts, live)
        q = torch.cat([(q_all[g] * acts[g]).sum(-1) for g in self.groups], -1)
        y, has_target = self.targets(batch)
        alive = torch.cat([live[g] for g in self.groups], -1)
        td = masked_mean((q - y) ** 2, alive & has_target)
        reg_mask = (allowed & alive.unsqueeze(-1)).unsqueeze(-3).expand_as(logits)
        reg = self.a.attend_reg * self.a.attend_heads * masked_mean(logits ** 2, reg_mask)
        return td + reg, {"loss_q": td.detach(), "loss_attend_reg": reg.detach(), "q": masked_mean(q, alive).detach()}

    def actor_losses(self, batch: TensorDict) -> dict[str, Tensor]:
        """Per group the soft policy-gradient loss with the counterfactual baseline (module docstring)."""
        a = self.a
        obs, _, live = self._inputs(batch)
        logits, idx, onehot = self._sample(self.online, obs)
        with torch.no_grad():  # the advantage is a constant: the actor loss trains the actors only
            q_all, _, _ = self.online["critic"](obs, onehot, live)
        losses = {}
        for g in self.groups:
            logp = torch.log_softmax(logits[g], -1)
            q = q_all[g].gather(-1, idx[g].unsqueeze(-1)).squeeze(-1)
            baseline = (q_all[g] * logp.exp()).sum(-1)  # v = sum_b pi(b) Q(b)
            logp_a = logp.gather(-1, idx[g].unsqueeze(-1)).squeeze(-1)
            pg = logp_a * (logp_a / a.reward_scale - (q - baseline)).detach()
            losses[g] = masked_mean(pg, live[g]) + a.policy_reg * masked_mean((logits[g] ** 2).mean(-1), live[g])
            self.last_entropy[g] = masked_mean(-(logp.exp() * logp).sum(-1), live[g]).detach()
        return losses

    def train_step(self, batch: TensorDict) -> dict[str, Tensor]:
        loss, stats = self.critic_loss(batch)
        stats["grad_norm_critic"] = self.optimize(loss, self.critic_optimizer, list(self.online["critic"].parameters()),
                                                  "critic")
        actor_losses = self.actor_losses(batch)
        for g, loss_g in actor_losses.items():
            self.optimize(loss_g, self.actor_optimizers[g], list(self.online["actor"][g].parameters()), f"actor ({g})",
                          self.a.policy_max_grad_norm)
        stats["loss_actor"] = torch.stack([v.detach() for v in actor_losses.values()]).mean()
        stats["entropy"] = torch.stack(list(self.last_entropy.values())).mean()  # nats, over live agent-steps
        return stats
