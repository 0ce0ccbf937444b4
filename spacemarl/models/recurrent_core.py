"""The recurrent cores every actor and critic ends in: :class:`RecurrentMLP` (MLP -> GRU -> head, one
network shared by every agent) and :class:`PerAgentCore` (one RecurrentMLP per agent), on flat batches.

``RecurrentMLP.fused_sequence`` (on by default) runs the GRU over a sequence as one autograd node
(:mod:`spacemarl.models.gru`) instead of a loop of cell steps; both give the same numbers to float rounding.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from spacemarl.models.gru import gru_sequence


def _init_linear(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class RecurrentMLP(nn.Module):
    """MLP(in -> hidden -> hidden, ReLU) -> GRU(hidden) -> Linear head, on flat batches [M, ...].

    With ``recurrent=False`` it is MLP -> head; the hidden state is passed through untouched.
    Initialisation as in MAPPO: orthogonal, gain sqrt(2) for hidden layers, ``head_gain`` for the head.
    """

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 64, recurrent: bool = True, head_gain: float = 0.01):
        super().__init__()
        self.in_dim, self.out_dim, self.hidden, self.recurrent = in_dim, out_dim, hidden, recurrent
        relu_gain = math.sqrt(2.0)
        self.mlp = nn.Sequential(_init_linear(nn.Linear(in_dim, hidden), relu_gain), nn.ReLU(),
                                 _init_linear(nn.Linear(hidden, hidden), relu_gain), nn.ReLU())
        self.gru = nn.GRUCell(hidden, hidden) if recurrent else None
        if self.gru is not None:
            nn.init.orthogonal_(self.gru.weight_ih)
            nn.init.orthogonal_(self.gru.weight_hh)
            nn.init.zeros_(self.gru.bias_ih)
            nn.init.zeros_(self.gru.bias_hh)
        self.head = _init_linear(nn.Linear(hidden, out_dim), head_gain)
        self.fused_sequence = True

    @property
    def state_size(self) -> int:
        """Width of the recurrent state (kept = hidden even without recurrence, for uniform buffers)."""
        return self.hidden

    def forward_step(self, x: Tensor, h: Tensor, is_init: Tensor, active: Tensor | None = None
                     ) -> tuple[Tensor, Tensor]:
        """x [M, in], h [M, hidden], is_init [M] bool, active [M] bool or None -> (out [M, out], h_new [M, hidden]).

        Where ``active`` is False the state is carried over unchanged (the episode-start reset still applies).
        """
        feat = self.mlp(x)
        if self.gru is None:
            return self.head(feat), h
        h = torch.where(is_init.unsqueeze(-1), torch.zeros_like(h), h)
        h_new = self.gru(feat, h)
        if active is not None:
            h_new = torch.where(active.unsqueeze(-1), h_new, h)
        return self.head(h_new), h_new

    def forward_sequence(self, x: Tensor, h0: Tensor, is_init: Tensor, active: Tensor | None = None
                         ) -> tuple[Tensor, Tensor]:
        """x [M, T, in], h0 [M, hidden], is_init [M, T] bool, active [M, T] or None
        -> (out [M, T, out], h_last [M, hidden]).

        Equals ``forward_step`` applied for t = 0..T-1; the MLP runs once on all steps, the GRU loops over T.
        """
        out, states = self.forward_sequence_states(x, h0, is_init, active)
        return out, h0 if states is None else states[:, -1]

    def forward_sequence_states(self, x: Tensor, h0: Tensor, is_init: Tensor, active: Tensor | None = None
                                ) -> tuple[Tensor, Tensor | None]:
        """As :meth:`forward_sequence`, returning the state after every step [M, T, hidden] (None without a GRU)."""
        feat = self.mlp(x)
        if self.gru is None:
            return self.head(feat), None
        if self.fused_sequence:
            states = gru_sequence(self.gru, feat, h0, is_init, active)
            return self.head(states), states
        h, zero, outs = h0, torch.zeros_like(h0), []
        for t in range(x.shape[1]):
            h_in = torch.where(is_init[:, t].unsqueeze(-1), zero, h)
            h = self.gru(feat[:, t], h_in)
            if active is not None:
                h = torch.where(active[:, t].unsqueeze(-1), h, h_in)
            outs.append(h)
        states = torch.stack(outs, 1)
        return self.head(states), states


class PerAgentCore(nn.Module):
    """One :class:`RecurrentMLP` per agent (``actor_sharing: individual``, SPEC 7) behind RecurrentMLP's
    interface. Rows are ``(*, N)`` flattened with the agent index fastest (as :class:`AgentNet` lays
    them out); agent k's rows go through network k (a loop over the N networks, each on all its rows)."""

    def __init__(self, n_agents: int, in_dim: int, out_dim: int, hidden: int = 64, recurrent: bool = True,
                 head_gain: float = 0.01):
        super().__init__()
        self.nets = nn.ModuleList(RecurrentMLP(in_dim, out_dim, hidden, recurrent, head_gain) for _ in range(n_agents))
        self.n_agents, self.in_dim, self.out_dim, self.hidden, self.recurrent = n_agents, in_dim, out_dim, hidden, recurrent

    @property
    def state_size(self) -> int:
        return self.hidden

    def _split(self, *xs: Tensor | None) -> list[list[Tensor | None]]:
        n = self.n_agents
        if xs[0].shape[0] % n:
            raise ValueError(f"PerAgentCore for {n} agents got {xs[0].shape[0]} rows (not a multiple of {n})")
        return [[None if x is None else x.view(-1, n, *x.shape[1:])[:, k] for x in xs] for k in range(n)]

    @staticmethod
    def _join(parts: list[Tensor]) -> Tensor:
        out = torch.stack(parts, 1)  # [M/N, N, ...]
        return out.reshape(-1, *out.shape[2:])

    def forward_step(self, x: Tensor, h: Tensor, is_init: Tensor, active: Tensor | None = None
                     ) -> tuple[Tensor, Tensor]:
        outs = [net.forward_step(*args) for net, args in zip(self.nets, self._split(x, h, is_init, active))]
        return self._join([o for o, _ in outs]), self._join([s for _, s in outs])

    def forward_sequence_states(self, x: Tensor, h0: Tensor, is_init: Tensor, active: Tensor | None = None
                                ) -> tuple[Tensor, Tensor | None]:
        outs = [net.forward_sequence_states(*args) for net, args in zip(self.nets, self._split(x, h0, is_init, active))]
        states = None if outs[0][1] is None else self._join([s for _, s in outs])
        return self._join([o for o, _ in outs]), states
