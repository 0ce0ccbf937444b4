"""VDN and QMIX: recurrent per-agent Q-networks trained through a team-value mixer (thesis chapter 3).

One gradient step, top to bottom (CleanRL style):
  Q_i(o_i^{1..T}, .)    GRU Q-network over whole episodes, shared by a group's agents
  Q_tot(t)              mixer of the chosen Q_i(t) (VDN: their sum; QMIX: a monotonic mix
                        conditioned on the state = every agent's observation, the global observation)
  y(t)                  team reward(t) + gamma * (1 - terminated(t)) * Q_tot^target(t+1) at the next
                        actions argmax_a Q_i(t+1) (double Q) or argmax of the target net
  loss                  mean over steps of (Q_tot(t) - y(t))^2        (A.2: MSE critic loss)
The time limit is a truncation, not a termination: targets bootstrap through it (as marlbenchmark
does); the last step of a truncated episode has no stored next observation and leaves the loss.
The team reward is the sum over agents of the standardised per-agent rewards (SPEC 3).
Agents that are not live (``valid & active``) at a step contribute Q = 0 to the mix.
Mixers are TorchRL's: ``VDNMixer`` and a :class:`torchrl.modules.models.multiagent.Mixer` with
marlbenchmark's two-layer hypernetworks (TorchRL's ``QMixer`` has one-layer ones).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules.models.multiagent import Mixer, VDNMixer

from spacemarl.algorithms import register_algorithm
from spacemarl.errors import ConfigError
from spacemarl.training.offpolicy import FeatureNormMLP, OffPolicyAlgorithm, OffPolicyConfig
from spacemarl.training.ppo_update import masked_mean


@dataclass
class ValueDecompositionConfig(OffPolicyConfig):
    """VDN / QMIX (``name``). Shared defaults: :class:`OffPolicyConfig`."""

    name: str = "vdn"
    mixer_embed: int = 32  # mb: --mixer_hidden_dim (QMIX only)
    hypernet_hidden: int = 64  # mb: --hypernet_hidden_dim, --hypernet_layers 2 (QMIX only)


class HyperQMixer(Mixer):
    """QMIX's monotonic mixer: |W1(s)| and |W2(s)| from two-layer hypernetworks, ELU, state bias V(s)."""

    def __init__(self, state_dim: int, n_agents: int, embed: int, hyper_hidden: int, device=None):
        super().__init__(n_agents=n_agents, needs_state=True, state_shape=(state_dim,), device=device)
        self.embed = embed

        def hyper(out: int) -> nn.Sequential:
            return nn.Sequential(nn.Linear(state_dim, hyper_hidden), nn.ReLU(), nn.Linear(hyper_hidden, out))
        self.w1, self.w2 = hyper(embed * n_agents), hyper(embed)
        self.b1 = nn.Linear(state_dim, embed)
        self.v = nn.Sequential(nn.Linear(state_dim, embed), nn.ReLU(), nn.Linear(embed, 1))

    def mix(self, chosen_action_value: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        lead = chosen_action_value.shape[:-2]
        q = chosen_action_value.reshape(-1, 1, self.n_agents)
        s = state.reshape(-1, state.shape[-1])
        w1 = self.w1(s).abs().view(-1, self.n_agents, self.embed)
        hidden = nn.functional.elu(torch.bmm(q, w1) + self.b1(s).unsqueeze(1))
        w2 = self.w2(s).abs().view(-1, self.embed, 1)
        return (torch.bmm(hidden, w2) + self.v(s).view(-1, 1, 1)).view(*lead, 1)


@register_algorithm("vdn", ValueDecompositionConfig)
@register_algorithm("qmix", ValueDecompositionConfig)
class ValueDecomposition(OffPolicyAlgorithm):
    """One Q-network per agent group, one mixer over every agent of every group, one Adam."""

    @classmethod
    def validate(cls, cfg: Any) -> None:
        super().validate(cfg)
        if cfg.algorithm.name not in ("vdn", "qmix"):
            raise ConfigError(f"algorithm.name={cfg.algorithm.name!r} is not a value-decomposition learner; "
                              "valid: vdn, qmix")

    def build(self, env: Any) -> None:
        a, m = self.a, self.cfg.model
        self.online["q"] = nn.ModuleDict({g: FeatureNormMLP(self.obs_dims[g], self.n_actions[g], m.hidden, m.recurrent,
                                                            a.feature_normalization) for g in self.groups})
        n_total = sum(self.n_agents.values())
        if a.name == "vdn":
            self.online["mixer"] = VDNMixer(n_agents=n_total, device=self.device)
        else:
            state_dim = sum(self.n_agents[g] * self.obs_dims[g] for g in self.groups)
            self.online["mixer"] = HyperQMixer(state_dim, n_total, a.mixer_embed, a.hypernet_hidden)
        self.optimizer = self.adam(self.online.parameters())

    def acting_nets(self, which: nn.ModuleDict) -> dict[str, nn.Module]:
        return dict(which["q"])

    def _mix(self, mixer: nn.Module, chosen: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        if self.a.name == "vdn":
            return mixer(chosen.unsqueeze(-1)).squeeze(-1)
        return mixer(chosen.unsqueeze(-1), state).squeeze(-1)

    def agent_values(self, which: str, g: str, gd: TensorDict, is_init: torch.Tensor) -> torch.Tensor:
        """Q_i [E, T, N, A] of group ``g`` over whole episodes, ``which`` = "online" or "target" (a hook:
        CACOM's agents also return their messages)."""
        return self.sequence_of(getattr(self, which)["q"][g], gd, is_init)

    def td_loss(self, batch: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean squared TD error of Q_tot, Q_tot [E, T] detached) on a sampled batch (module docstring)."""
        a = self.a
        is_init = batch.get("is_init")
        continues, has_target = self.bootstrap_masks(batch)
        chosen, nxt, team_r, states = [], [], 0.0, []
        for g in self.groups:
            gd = batch.get(g)
            live = gd.get("valid") & gd.get("active")
            q = self.agent_values("online", g, gd, is_init)  # [E, T, N, A]
            chosen.append(q.gather(-1, gd.get("action").unsqueeze(-1)).squeeze(-1) * live)
            with torch.no_grad():
                q_tgt = self.agent_values("target", g, gd, is_init)
                best = (q if a.double_q else q_tgt).argmax(-1, keepdim=True)
                nxt.append(self.next_step(q_tgt.gather(-1, best).squeeze(-1) * live))
            team_r = team_r + (self.rewards(gd, g) * gd.get("valid")).sum(-1)
            states.append((gd.get("observation") * live.unsqueeze(-1)).flatten(-2))
        state = torch.cat(states, -1)
        q_tot = self._mix(self.online["mixer"], torch.cat(chosen, -1), state)  # [E, T]
        with torch.no_grad():
            q_next = self._mix(self.target["mixer"], torch.cat(nxt, -1), self.next_step(state))
            y = team_r + a.gamma * continues * q_next
        return masked_mean((q_tot - y) ** 2, has_target), q_tot.detach()

    def train_step(self, batch: TensorDict) -> dict[str, torch.Tensor]:
        loss, q_tot = self.td_loss(batch)
        grad = self.optimize(loss, self.optimizer, list(self.online.parameters()), "TD")
        return {"loss_td": loss.detach(), "q_tot": q_tot.mean(), "grad_norm": grad}
