"""RMADDPG and MATD3: recurrent deterministic actors with a centralised recurrent critic (thesis chapter 3).

One gradient step, top to bottom (CleanRL style; marlbenchmark/off-policy ``r_maddpg`` / ``r_matd3``):
  x(t)        every agent's observation (zero where not live) and one-hot action, all groups: one team input
  Q(t)        GRU critic over x(1..t) from a zero state at the episode start; MATD3 has two (twin critics)
  a'(t+1)     target actors' actions: argmax one-hot, or (MATD3, target policy smoothing for discrete
              actions) a hard Gumbel-softmax sample of their logits
  y(t)        team reward(t) + gamma * (1 - terminated(t)) * min_k Q_k^target(t+1), the target critic's state
              taken over the buffer's x(1..t) and its last step fed the next observations and a'(t+1)
  critic      sum_k mean over steps with a target of (Q_k(t) - y(t))^2         (A.2: MSE critic loss)
  actor       every ``actor_update_interval`` critic steps: for each agent i (vectorised), the others'
              buffer actions kept and agent i's replaced, loss = -mean over live agents and steps of Q_1;
              then the Polyak target update. Agent i's action (``actor_gradient``):
                expected          sum_k pi_i(k) Q_1(.., a_i = e_k, ..): the critic at each of its 5 actions,
                                  the gradient through the actor's softmax (exact for discrete actions)
                straight_through  Q_1 at a hard Gumbel-softmax sample, the gradient through its softmax (mb)
The team reward is the sum over agents of the standardised per-agent rewards (SPEC 3). Actions are
explored by a Gumbel-max sample of the actor's logits with epsilon-greedy on top (marlbenchmark).

Why ``expected`` is the default (measured, tests/training/test_maddpg.py::test_tiny_problem_is_learned;
one-agent ground toy, seed 0, 40k frames): with marlbenchmark's straight-through estimator RMADDPG's
greedy success stays at 0.07 (random 0.08) with or without feature LayerNorm; with ``expected`` it is
1.00 from 28k frames (MATD3: 1.00 from 44k). The straight-through gradient is the critic's input
gradient at a one-hot vertex: it extrapolates to inputs (a one-hot plus a little of another action)
the critic never saw, favoured the current action (~0.4) far more than the true Q differences
(~0.05), and the actor's softmax saturated on one constant action within ~100 updates.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn

from spacemarl.algorithms import register_algorithm
from spacemarl.errors import ConfigError, check_choice, check_range
from spacemarl.models.actor_critic import AgentNet, AgentsLike
from spacemarl.training.offpolicy import FeatureNormMLP, OffPolicyAlgorithm, OffPolicyConfig
from spacemarl.training.ppo_update import masked_mean

ALGORITHMS = ("rmaddpg", "matd3")
ACTOR_GRADIENTS = ("straight_through", "expected")


@dataclass
class MADDPGConfig(OffPolicyConfig):
    """RMADDPG / MATD3 (``name``). Shared defaults: :class:`OffPolicyConfig` (lr 5e-4, tau 0.005, ...)."""

    name: str = "rmaddpg"
    # critic steps per actor (and target) step; 0 = the algorithm's own: matd3 2 (mb: R_MATD3 hard-codes
    # actor_update_interval=2, --actor_train_interval_step 2), rmaddpg 1 (mb: every step)
    actor_update_interval: int = 0
    # target actions a hard Gumbel-softmax sample instead of the argmax (TD3's target policy smoothing for
    # discrete actions, mb: get_actions(use_target=True)); None = the algorithm's own: matd3 yes, rmaddpg no
    target_smoothing: Optional[bool] = None
    gumbel_temperature: float = 1.0  # mb: gumbel_softmax(temperature=1.0)
    # How the actor's gradient is estimated. "straight_through" (mb): the critic's input gradient at a
    # hard Gumbel-softmax sample. "expected": the gradient of sum_k pi(k) Q(.., a_i = k, ..), the
    # critic evaluated at each of agent i's actions (exact for discrete actions).
    # Not mb's default: marlbenchmark's straight-through estimator does not learn our toy (module docstring).
    actor_gradient: str = "expected"


def gumbel_softmax_hard(logits: torch.Tensor, generator: torch.Generator, temperature: float = 1.0) -> torch.Tensor:
    """Straight-through hard Gumbel-softmax: one-hot forward, softmax gradient, noise from ``generator``."""
    u = torch.rand(logits.shape, generator=generator, dtype=logits.dtype, device=logits.device)
    y = torch.softmax((logits - (-(u.clamp_min(1e-20)).log()).log()) / temperature, -1)
    hard = F.one_hot(y.argmax(-1), y.shape[-1]).to(y.dtype)
    return (hard - y).detach() + y


class CentralCritic(AgentNet):
    """Team Q(x): the centralised input ``x`` [*, 1, in_dim] (one "agent" per world), LayerNorm'd (mb)."""

    def __init__(self, in_dim: int, hidden: int, recurrent: bool, feature_norm: bool):
        super().__init__(in_dim, 1, hidden, recurrent, head_gain=1.0)
        self.norm = nn.LayerNorm(in_dim) if feature_norm else nn.Identity()

    def features(self, agents: AgentsLike) -> torch.Tensor:
        return self.norm(agents["x"])

    def values(self, x: torch.Tensor, is_init: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [*, T, in], is_init [*, T] -> (Q [*, T], state after every step [*, T, hidden]) from a zero state."""
        h0 = self.initial_state(x.shape[:-2], 1, device=x.device)
        q, _, states = self.sequence_states({"x": x.unsqueeze(-2)}, h0, is_init)
        return q[..., 0, 0], states[..., 0, :]

    def values_after(self, x: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        """Q of the inputs ``x`` [*, T, in], each one step on from ``states`` [*, T, hidden] -> [*, T]."""
        lead = x.shape[:-1]
        flat = x.reshape(-1, x.shape[-1])
        no_init = torch.zeros(flat.shape[0], dtype=torch.bool, device=flat.device)
        q, _ = self.core.forward_step(self.norm(flat), states.reshape(-1, states.shape[-1]), no_init)
        return q.view(lead)


@register_algorithm("rmaddpg", MADDPGConfig)
@register_algorithm("matd3", MADDPGConfig)
class MADDPG(OffPolicyAlgorithm):
    """One actor per agent group, one (MATD3: two) centralised critic(s) over every agent; two Adams."""

    explore = "gumbel"  # mb: Gumbel-softmax sample, then epsilon-greedy

    @classmethod
    def validate(cls, cfg: Any) -> None:
        super().validate(cfg)
        a = cfg.algorithm
        if a.name not in ALGORITHMS:
            raise ConfigError(f"algorithm.name={a.name!r} is not a MADDPG-family learner; "
                              f"valid: {', '.join(ALGORITHMS)}")
        check_range("algorithm.actor_update_interval", a.actor_update_interval, 0)
        check_range("algorithm.gumbel_temperature", a.gumbel_temperature, 0.0, low_inclusive=False)
        check_choice("algorithm.actor_gradient", a.actor_gradient, ACTOR_GRADIENTS)

    def build(self, env: Any) -> None:
        a, m = self.a, self.cfg.model
        self.twin = a.name == "matd3"
        self.actor_interval = a.actor_update_interval or (2 if self.twin else 1)
        self.smoothing = self.twin if a.target_smoothing is None else a.target_smoothing
        self.online["actor"] = nn.ModuleDict({g: FeatureNormMLP(self.obs_dims[g], self.n_actions[g], m.hidden,
                                                                m.recurrent, a.feature_normalization, head_gain=0.01)
                                              for g in self.groups})
        in_dim = sum(self.n_agents[g] * (self.obs_dims[g] + self.n_actions[g]) for g in self.groups)
        self.online["critic"] = nn.ModuleList([CentralCritic(in_dim, m.hidden, m.recurrent, a.feature_normalization)
                                               for _ in range(2 if self.twin else 1)])
        self.actor_optimizer = self.adam(self.online["actor"].parameters())
        self.critic_optimizer = self.adam(self.online["critic"].parameters())
        self._actor_updated = False
        self._actor_losses: list[torch.Tensor] = []

    def acting_nets(self, which: nn.ModuleDict) -> dict[str, nn.Module]:
        return dict(which["actor"])

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_optimizer, "critic": self.critic_optimizer}

    # ---------------------------------------------------------------- the update
    def _team_inputs(self, batch: TensorDict
                     ) -> tuple[torch.Tensor, list[torch.Tensor], list[torch.Tensor], torch.Tensor]:
        """(state [E, T, S], per group one-hot buffer actions [E, T, N, A] and live masks [E, T, N],
        team reward [E, T])."""
        obs, acts, lives, team_r = [], [], [], 0.0
        for g in self.groups:
            gd = batch.get(g)
            live = gd.get("valid") & gd.get("active")
            m = live.unsqueeze(-1).to(gd.get("observation").dtype)
            obs.append((gd.get("observation") * m).flatten(-2))
            acts.append(F.one_hot(gd.get("action"), self.n_actions[g]).to(m.dtype) * m)
            lives.append(live)
            team_r = team_r + (self.rewards(gd, g) * gd.get("valid")).sum(-1)
        return torch.cat(obs, -1), acts, lives, team_r

    def _actor_actions(self, which: nn.ModuleDict, batch: TensorDict, lives: list[torch.Tensor], sample: bool
                       ) -> list[torch.Tensor]:
        """Per group the one-hot actions [E, T, N, A] of ``which``'s actors: straight-through Gumbel-softmax
        samples (``sample``) or the argmax."""
        out = []
        for g, live in zip(self.groups, lives):
            logits = self.sequence_of(which["actor"][g], batch.get(g), batch.get("is_init"))
            if sample:
                a = gumbel_softmax_hard(logits, self.explore_gen, self.a.gumbel_temperature)
            else:
                a = F.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)
            out.append(a * live.unsqueeze(-1).to(a.dtype))
        return out

    def critic_loss(self, batch: TensorDict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Sum over the critics of the mean squared TD error to the (twin-min) target y."""
        is_init = batch.get("is_init")
        continues, has_target = self.bootstrap_masks(batch)
        state, acts, lives, team_r = self._team_inputs(batch)
        x = torch.cat([state, *(a.flatten(-2) for a in acts)], -1)
        qs = [c.values(x, is_init)[0] for c in self.online["critic"]]
        with torch.no_grad():
            nxt = self._actor_actions(self.target, batch, lives, self.smoothing)
            x_next = self.next_step(torch.cat([state, *(a.flatten(-2) for a in nxt)], -1))
            q_next = torch.stack([c.values_after(x_next, c.values(x, is_init)[1])
                                  for c in self.target["critic"]]).amin(0)
            y = team_r + self.a.gamma * continues * q_next
        loss = sum(masked_mean((q - y) ** 2, has_target) for q in qs)
        return loss, {"q": qs[0].detach().mean(), "target_q": y.mean()}

    @staticmethod
    def previous_step(x: torch.Tensor) -> torch.Tensor:
        """x [E, T, ...] shifted one step on in time (entry t holds t-1); step 0 (the episode start) gets zeros."""
        return torch.cat([torch.zeros_like(x[:, :1]), x[:, :-1]], 1)

    def _candidates(self, batch: TensorDict, g: str, live: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Group ``g``'s agents' candidate actions [n, K, E, T, A] for the actor loss and their weights
        [n, K, E, T]: one straight-through sample of weight 1, or (``expected``) every action k weighted by
        the actor's probability pi(k), through which the gradient flows."""
        logits = self.sequence_of(self.online["actor"][g], batch.get(g), batch.get("is_init"))  # [E, T, n, A]
        if self.a.actor_gradient == "expected":
            n_act = logits.shape[-1]
            eye = torch.eye(n_act, dtype=logits.dtype, device=logits.device)
            cand = eye.view(1, n_act, 1, 1, n_act).expand(logits.shape[-2], n_act, *logits.shape[:2], n_act)
            return cand, torch.softmax(logits, -1).permute(2, 3, 0, 1)
        a = gumbel_softmax_hard(logits, self.explore_gen, self.a.gumbel_temperature)
        a = a * live.unsqueeze(-1).to(a.dtype)
        return a.permute(2, 0, 1, 3).unsqueeze(1), torch.ones_like(a[..., 0]).permute(2, 0, 1).unsqueeze(1)

    def actor_loss(self, batch: TensorDict) -> torch.Tensor:
        """-mean over live agents and steps of Q_1 with agent i's action (vectorised over agents) from its
        actor and every other agent's from the buffer; the critic's state is its state over the buffer's
        history up to t-1 (mb)."""
        is_init = batch.get("is_init")
        state, acts, lives, _ = self._team_inputs(batch)
        critic = self.online["critic"][0]
        critic.requires_grad_(False)  # the actor loss trains the actors only (mb: freeze Q-networks)
        try:
            _, states = critic.values(torch.cat([state, *(a.flatten(-2) for a in acts)], -1), is_init)
            before = self.previous_step(states)  # [E, T, hidden]
            scores, live_all = [], []
            for gi, g in enumerate(self.groups):
                n = self.n_agents[g]
                cand, weight = self._candidates(batch, g, lives[gi])  # [n, K, E, T, A], [n, K, E, T]
                k = cand.shape[1]
                sel = torch.eye(n, dtype=state.dtype, device=state.device).view(n, 1, 1, 1, n, 1)
                mine = acts[gi] + sel * (cand.unsqueeze(-2) - acts[gi])  # [n, K, E, T, n, A]
                blocks = [mine.flatten(-2) if h == g else acts[hi].flatten(-2).expand(n, k, *acts[hi].shape[:2], -1)
                          for hi, h in enumerate(self.groups)]
                x = torch.cat([state.expand(n, k, *state.shape), *blocks], -1)
                q = critic.values_after(x, before.expand(n, k, *before.shape))  # [n, K, E, T]
                scores.append((weight * q).sum(1))
                live_all.append(lives[gi].movedim(-1, 0))
        finally:
            critic.requires_grad_(True)
        return -masked_mean(torch.cat(scores), torch.cat(live_all))

    def train_step(self, batch: TensorDict) -> dict[str, torch.Tensor]:
        loss, stats = self.critic_loss(batch)
        stats["loss_critic"] = loss.detach()
        stats["grad_norm_critic"] = self.optimize(loss, self.critic_optimizer,
                                                  list(self.online["critic"].parameters()), "critic")
        self._actor_updated = self.updates % self.actor_interval == 0  # mb: num_updates % interval == 0
        if self._actor_updated:
            loss = self.actor_loss(batch)
            self.optimize(loss, self.actor_optimizer, list(self.online["actor"].parameters()), "actor")
            self._actor_losses.append(loss.detach())
        return stats

    def update_targets(self) -> None:
        """Polyak targets move only after an actor step (mb); hard copies keep their own schedule."""
        if self.a.target_update == "hard" or self._actor_updated:
            super().update_targets()

    def update(self, data: TensorDict) -> dict[str, float]:
        self._actor_losses = []
        stats = super().update(data)
        if self._actor_losses:  # averaged over the actor steps only
            stats["loss_actor"] = float(torch.stack(self._actor_losses).mean())
        return stats
