"""Actors and critics of SpaceMARL (graph) and RMAPPO (MLP), shared across agents (SPEC 5).

Every module maps the ``"agents"`` entries of an observation tensordict to per-agent outputs
through the same two methods (see :mod:`spacemarl.models` for the contract):

* ``step(agents, h, is_init) -> (out [*, N, D], h_new [*, N, S])``: one time step.
* ``sequence(agents, h0, is_init) -> (out [*, T, N, D], h_last [*, N, S])``: T steps at once.

``agents`` is anything indexable by key (``TensorDictBase`` or ``dict``) holding
``observation`` [*, N, obs_dim] and, for graph models, ``node_features``, ``node_type``,
``edge_mask``, ``edge_dist``, and optionally the masks ``active`` (the agent decides at this
step) and ``valid`` (the agent's entry exists) [*, N] bool, both all-true when absent.
``is_init`` marks the steps at which an episode starts: the recurrent state is reset to zero
before such a step is processed. The recurrent state advances only at an agent's active steps;
an agent that is not valid, or not active, sends no message and leaves every pooled input.

Fast paths (on by default, each equal to its reference to float rounding; :func:`set_fast_paths`
switches them all): ``RecurrentMLP.fused_sequence`` (:mod:`spacemarl.models.recurrent_core`) runs the GRU over a sequence as one autograd
node (:mod:`spacemarl.models.gru`) instead of a loop of cell steps; ``AgentNet.dedupe`` runs the core
of a critic whose input is the same for every agent (``agent_invariant``) once per world instead of
once per agent, where every agent is live and the agents' states agree.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Union

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn

from spacemarl.models.graph_encoder import GraphEncoder
from spacemarl.models.recurrent_core import PerAgentCore, RecurrentMLP

AgentsLike = Union[TensorDictBase, Mapping[str, Tensor]]

GRAPH_KEYS = ("node_features", "node_type", "edge_mask", "edge_dist")


class AgentNet(nn.Module):
    """Base of every actor and critic: per-agent input features -> shared :class:`RecurrentMLP`.

    Subclasses implement :meth:`features` (``agents`` [*, N] -> [*, N, in_dim]). ``agent_invariant``:
    the features are the same for every agent (centralised critics), so with every agent live and
    equal states the core's outputs are too (:meth:`sequence` then runs it once, ``dedupe``).
    """

    agent_invariant = False

    def __init__(self, in_dim: int, out_dim: int, hidden: int, recurrent: bool, head_gain: float,
                 per_agent: int | None = None):
        super().__init__()
        # per_agent=N: one core per agent (PerAgentCore), else one core shared by every agent
        self.core = (RecurrentMLP(in_dim, out_dim, hidden, recurrent, head_gain) if per_agent is None
                     else PerAgentCore(per_agent, in_dim, out_dim, hidden, recurrent, head_gain))
        self.dedupe = True
        # False: the env's active/valid masks are ignored (every agent acts and is live at every step;
        # SPEC 7's synchronous learner in the async env)
        self.uses_masks = True

    def _inputs(self, agents: AgentsLike) -> AgentsLike:
        """``agents`` without the masks when this network ignores them."""
        if self.uses_masks or not any(k in agents.keys() for k in ("active", "valid")):
            return agents
        if isinstance(agents, TensorDictBase):
            return agents.exclude("active", "valid")
        return {k: v for k, v in agents.items() if k not in ("active", "valid")}

    @property
    def state_size(self) -> int:
        return self.core.state_size

    @property
    def out_dim(self) -> int:
        return self.core.out_dim

    def features(self, agents: AgentsLike) -> Tensor:
        raise NotImplementedError

    def initial_state(self, batch_shape: int | tuple[int, ...] | torch.Size, n_agents: int,
                      device: torch.device | str | None = None) -> Tensor:
        """Zero recurrent state [*batch_shape, N, state_size]."""
        if isinstance(batch_shape, int):
            batch_shape = (batch_shape,)
        p = next(self.parameters())
        return torch.zeros(*batch_shape, n_agents, self.state_size, dtype=p.dtype,
                           device=p.device if device is None else device)

    @staticmethod
    def _agent_mask(is_init: Tensor, shape: torch.Size) -> Tensor:
        """is_init [*], [*, 1] or [*, N] -> bool [*, N] for a batch of agent shape ``shape`` = (*, N)."""
        is_init = is_init.to(torch.bool)
        if is_init.dim() == len(shape) - 1:
            is_init = is_init.unsqueeze(-1)
        return is_init.expand(shape)

    def step(self, agents: AgentsLike, h: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        """One step. agents [*, N], h [*, N, S], is_init [*], [*, 1] or [*, N] (bool).
        Returns (out [*, N, out_dim], h_new [*, N, S])."""
        agents = self._inputs(agents)
        x = self.features(agents)
        lead = x.shape[:-1]
        init = self._agent_mask(is_init, lead)
        active = agent_masks(agents)
        out, h_new = self.core.forward_step(x.reshape(-1, x.shape[-1]), h.reshape(-1, h.shape[-1]),
                                            init.reshape(-1), None if active is None else active.reshape(-1))
        return out.view(*lead, -1), h_new.view(*lead, -1)

    def sequence(self, agents: AgentsLike, h0: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        """T steps. agents [*, T, N], h0 [*, N, S] (state before step 0), is_init [*, T], [*, T, 1] or [*, T, N].
        Returns (out [*, T, N, out_dim], h_last [*, N, S])."""
        out, h_last, _ = self._sequence(agents, h0, is_init, False)
        return out, h_last

    def sequence_states(self, agents: AgentsLike, h0: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """As :meth:`sequence`, also returning the state after every step [*, T, N, S]."""
        return self._sequence(agents, h0, is_init, True)

    def _sequence(self, agents: AgentsLike, h0: Tensor, is_init: Tensor, want_states: bool
                  ) -> tuple[Tensor, Tensor, Tensor | None]:
        agents = self._inputs(agents)
        x = self.features(agents)  # [*, T, N, in]
        *lead, t, n, d = x.shape
        init = self._agent_mask(is_init, x.shape[:-1])
        active = agent_masks(agents)
        h0_in = h0
        if self._can_dedupe(init, active, h0):
            x, init, active, h0 = x[..., :1, :], init[..., :1], None, h0[..., :1, :]  # one agent stands for all
        m = x.shape[-2]
        xs = x.movedim(-2, -3).reshape(-1, t, d)  # [(*, N), T, in]
        init = init.movedim(-1, -2).reshape(-1, t)
        if active is not None:
            active = active.movedim(-1, -2).reshape(-1, t)
        h0f = h0.reshape(-1, h0.shape[-1])
        out, states = self.core.forward_sequence_states(xs, h0f, init, active)
        out = out.reshape(*lead, m, t, -1).movedim(-3, -2)  # [*, T, N, out]
        if states is None:  # no recurrence: the state passes through
            h_last = h0_in
            states = h0_in.unsqueeze(-3).expand(*lead, t, n, -1) if want_states else None
            return (out.expand(*lead, t, n, -1) if m != n else out), h_last, states
        states = states.reshape(*lead, m, t, -1).movedim(-3, -2)  # [*, T, N, S]
        h_last = states[..., -1, :, :]
        if m != n:
            out, states, h_last = out.expand(*lead, t, n, -1), states.expand(*lead, t, n, -1), h_last.expand(*lead, n, -1)
        return out, h_last, states if want_states else None

    def _can_dedupe(self, init: Tensor, active: Tensor | None, h0: Tensor) -> bool:
        """Every agent's core sees the same inputs: invariant features, all live, equal resets and states."""
        if not (self.agent_invariant and self.dedupe) or init.shape[-1] < 2 or not isinstance(self.core, RecurrentMLP):
            return False
        if active is not None and not bool(active.all()):
            return False
        return bool((init == init[..., :1]).all()) and bool((h0 == h0[..., :1, :]).all())

    def forward(self, agents: AgentsLike, h: Tensor, is_init: Tensor) -> tuple[Tensor, Tensor]:
        """Alias of :meth:`step`."""
        return self.step(agents, h, is_init)


def _get(agents: AgentsLike, key: str) -> Tensor | None:
    return agents.get(key, None) if isinstance(agents, (TensorDictBase, Mapping)) else None


def agent_masks(agents: AgentsLike) -> Tensor | None:
    """valid & active [*, N] bool of the ``agents`` entries, or None when neither mask is present."""
    valid, active = _get(agents, "valid"), _get(agents, "active")
    if valid is None and active is None:
        return None
    if valid is None:
        return active.to(torch.bool)
    return valid.to(torch.bool) if active is None else valid.to(torch.bool) & active.to(torch.bool)


def _graph_inputs(agents: AgentsLike) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Encoder inputs; edges from agents that are not valid and active at this step are removed."""
    try:
        nf, nt, edge_mask, dist = (agents[k] for k in GRAPH_KEYS)
    except KeyError as err:
        raise KeyError(f"graph models need agents entries {GRAPH_KEYS} (env info_mode='graph'); missing {err}")
    live = agent_masks(agents)  # [*, N]
    if live is not None:
        n, e = edge_mask.shape[-2:]
        sender = torch.cat([live, live.new_ones(*live.shape[:-1], e - n)], -1)  # agents are entities 0..N-1
        edge_mask = edge_mask.to(torch.bool) & sender.unsqueeze(-2)
    return nf, nt, edge_mask, dist


def _masked_agent_mean(x: Tensor, live: Tensor | None) -> Tensor:
    """Mean over the agent dim (-2) of x [*, N, H], over live agents only; broadcast back to [*, N, H]."""
    if live is None:
        return x.mean(-2, keepdim=True).expand_as(x)
    w = live.to(x.dtype).unsqueeze(-1)
    return ((x * w).sum(-2, keepdim=True) / w.sum(-2, keepdim=True).clamp_min(1.0)).expand_as(x)


def _zero_dead(obs: Tensor, live: Tensor | None) -> Tensor:
    """obs [*, N, D] with the rows of agents that are not live set to zero."""
    return obs if live is None else obs * live.to(obs.dtype).unsqueeze(-1)


class GraphActor(AgentNet):
    """pi(a_i | o_i, g(i)): [own-node embedding in g(i) (graph_hidden), local observation] -> logits.

    ``per_agent=N``: each agent its own MLP + GRU + head (``actor_sharing: individual``); the encoder
    (the communication module) is shared."""

    def __init__(self, encoder: GraphEncoder, obs_dim: int = 6, n_actions: int = 5, hidden: int = 64,
                 recurrent: bool = True, per_agent: int | None = None):
        super().__init__(encoder.hidden + obs_dim, n_actions, hidden, recurrent, head_gain=0.01, per_agent=per_agent)
        self.encoder = encoder

    def features(self, agents: AgentsLike) -> Tensor:
        emb = self.encoder(*_graph_inputs(agents))
        return torch.cat([emb, agents["observation"].to(emb.dtype)], -1)


class GraphCritic(AgentNet):
    """V: X_agg = mean over the live agents of their own-node embeddings, the same for every agent.

    With ``global_state=True`` the concatenated local observations of all agents are appended
    (fixes the input size to ``n_agents``). AsyncCoMARL's critic (SPEC 7) appends agent i's own
    observation (``own_observation``) and, optionally, its one-hot action (``action_dim`` > 0: needs
    ``action`` in ``agents``); either makes the input differ per agent.
    """

    agent_invariant = True

    def __init__(self, encoder: GraphEncoder, hidden: int = 64, recurrent: bool = True, global_state: bool = False,
                 obs_dim: int = 6, n_agents: int | None = None, own_observation: bool = False, action_dim: int = 0):
        if global_state and n_agents is None:
            raise ValueError("GraphCritic(global_state=True) needs n_agents")
        extra = (obs_dim * n_agents if global_state else 0) + (obs_dim if own_observation else 0) + action_dim
        super().__init__(encoder.hidden + extra, 1, hidden, recurrent, head_gain=1.0)
        self.encoder, self.global_state = encoder, global_state
        self.own_observation, self.action_dim = own_observation, action_dim
        if own_observation or action_dim:
            self.agent_invariant = False

    def features(self, agents: AgentsLike) -> Tensor:
        emb = self.encoder(*_graph_inputs(agents))  # [*, N, H]
        live = agent_masks(agents)
        parts = [_masked_agent_mean(emb, live)]
        if self.global_state:
            obs = _zero_dead(agents["observation"].to(emb.dtype), live)
            parts.append(obs.flatten(-2).unsqueeze(-2).expand(*obs.shape[:-1], -1))
        if self.own_observation:
            parts.append(agents["observation"].to(emb.dtype))
        if self.action_dim:
            if "action" not in agents.keys():
                raise KeyError("GraphCritic(action_dim > 0) needs agents['action'] (model.critic_uses_action=true)")
            parts.append(torch.nn.functional.one_hot(agents["action"], self.action_dim).to(emb.dtype))
        return torch.cat(parts, -1) if len(parts) > 1 else parts[0]


class MLPActor(AgentNet):
    """RMAPPO actor on the agent's own observation vector (local or global info mode); ``per_agent=N``:
    one network per agent."""

    def __init__(self, obs_dim: int, n_actions: int = 5, hidden: int = 64, recurrent: bool = True,
                 per_agent: int | None = None, feature_norm: bool = False):
        super().__init__(obs_dim, n_actions, hidden, recurrent, head_gain=0.01, per_agent=per_agent)
        self.norm = nn.LayerNorm(obs_dim) if feature_norm else nn.Identity()

    def features(self, agents: AgentsLike) -> Tensor:
        return self.norm(agents["observation"])


class MLPCritic(AgentNet):
    """RMAPPO centralised critic: all agents' observations concatenated, broadcast to every agent."""

    agent_invariant = True

    def __init__(self, obs_dim: int, n_agents: int, hidden: int = 64, recurrent: bool = True,
                 feature_norm: bool = False):
        super().__init__(obs_dim * n_agents, 1, hidden, recurrent, head_gain=1.0)
        self.n_agents = n_agents
        self.norm = nn.LayerNorm(obs_dim * n_agents) if feature_norm else nn.Identity()

    def features(self, agents: AgentsLike) -> Tensor:
        obs = agents["observation"]
        if obs.shape[-2] != self.n_agents:
            raise ValueError(f"MLPCritic was built for n_agents={self.n_agents}, got {obs.shape[-2]} agents")
        obs = _zero_dead(obs, agent_masks(agents))
        return self.norm(obs.flatten(-2)).unsqueeze(-2).expand(*obs.shape[:-1], -1)


def set_fast_paths(module: nn.Module, enabled: bool) -> None:
    """Switch the fast paths of every network in ``module`` on (the default) or off (the reference paths):
    the graph encoders' fused attention, the fused GRU sequence and the critics' per-world core."""
    for m in module.modules():
        if isinstance(m, GraphEncoder):
            m.attention = "auto" if enabled else "torch"
        elif isinstance(m, RecurrentMLP):
            m.fused_sequence = enabled
        elif isinstance(m, AgentNet):
            m.dedupe = enabled
