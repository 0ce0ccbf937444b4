"""TD(lambda) returns over whole stored episodes, for value learners that bootstrap from a target net.

Forward view, computed backwards over time (as pymarl's ``build_td_lambda_targets``):

    G_t = r_t + gamma * c_t * [ Q_{t+1} + lambda * m_{t+1} * (G_{t+1} - Q_{t+1}) ]

with ``c_t`` = 1 - terminated(t) and ``m_{t+1}`` = 1 where step t+1 has a return of its own (it is in
the same episode and not the last step of a truncated one). Where it has none the recursion stops
and bootstraps from Q_{t+1} alone, which is the one-step target; lambda = 0 gives it everywhere,
lambda = 1 the Monte-Carlo return bootstrapped only at the truncation.
"""
from __future__ import annotations

import torch
from torch import Tensor


def lambda_returns(rewards: Tensor, next_values: Tensor, continues: Tensor, has_return: Tensor,
                   gamma: float, lam: float) -> Tensor:
    """TD(lambda) returns [E, T] (module docstring).

    rewards, next_values (Q_{t+1} stored at t), continues (1 - terminated): [E, T] float;
    has_return [E, T] bool: step t has a return (its own target); read at t+1 as ``m_{t+1}``.
    Entries where ``has_return`` is False are not meaningful and must stay out of a loss.
    """
    t_len = rewards.shape[1]
    nxt_has = torch.cat([has_return[:, 1:], torch.zeros_like(has_return[:, :1])], 1).to(rewards.dtype)
    out = torch.empty_like(rewards)
    g_next = torch.zeros_like(rewards[:, 0])
    for t in range(t_len - 1, -1, -1):  # a recursion over time: each step needs the next one's return
        q = next_values[:, t]
        g_next = rewards[:, t] + gamma * continues[:, t] * (q + lam * nxt_has[:, t] * (g_next - q))
        out[:, t] = g_next
    return out
