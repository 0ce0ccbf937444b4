"""Masked PPO pieces, written out (CleanRL style): GAE over each agent's live steps, losses as masked means.

"Live" = the agent's entry exists (``valid``) and it decides at this step (``active``). A step
that is not live never enters a mean, an advantage or a normaliser statistic: GAE skips it
(the discount applies per decision, SPEC 7), and its reward is dropped.
"""
from __future__ import annotations

import torch


class TrainingError(RuntimeError):
    """Training cannot continue (e.g. a NaN loss); the last good checkpoint is kept."""


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``x`` over the entries where ``mask`` is true (0 when there are none)."""
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


def masked_normalize(x: torch.Tensor, mask: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """(x - mean) / (std + eps) over the masked entries (unbiased std, as ``Tensor.std``); others 0."""
    sel = x[mask]
    if sel.numel() < 2:
        return torch.where(mask, x - sel.mean() if sel.numel() else x, torch.zeros_like(x))
    return torch.where(mask, (x - sel.mean()) / (sel.std() + eps), torch.zeros_like(x))


@torch.no_grad()
def masked_gae(reward: torch.Tensor, value: torch.Tensor, done: torch.Tensor, live: torch.Tensor,
               gamma: float, lam: float, carry: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns [B, T, N] over each agent's live steps.

    reward, value [B, T, N]; done [B, T] (the episode ends after step t: terminal, as the
    observation has no clock); live [B, T, N] bool. The value after a live step is that of the
    agent's next live step in the same episode (0 after the episode's end), discounted by one
    gamma per decision. Entries that are not live get advantage 0 and return 0; their rewards are
    dropped, except at ``carry`` steps [B, T, N] (not live), whose rewards are added, undiscounted,
    to the agent's previous live step in the episode (rewards between decisions, SPEC 7
    ``between_decisions: accumulate``). With every step live this is the standard GAE.
    """
    b, t_len, n = value.shape
    adv = torch.zeros_like(value)
    next_value = torch.zeros(b, n, dtype=value.dtype, device=value.device)
    next_adv = torch.zeros_like(next_value)
    pending = torch.zeros_like(next_value)  # carried rewards after the current step, up to the next live one
    for t in range(t_len - 1, -1, -1):
        cont = (~done[:, t]).to(value.dtype).unsqueeze(-1)  # [B, 1]
        nv, na = next_value * cont, next_adv * cont
        live_t = live[:, t]
        r = reward[:, t]
        if carry is not None:
            pend = pending * cont
            r = r + pend
            pending = torch.where(live_t, torch.zeros_like(pend), torch.where(carry[:, t], pend + reward[:, t], pend))
        delta = r + gamma * nv - value[:, t]
        a = delta + gamma * lam * na
        adv[:, t] = torch.where(live_t, a, torch.zeros_like(a))
        next_value = torch.where(live_t, value[:, t], nv)
        next_adv = torch.where(live_t, a, na)
    ret = torch.where(live, adv + value, torch.zeros_like(value))
    return adv, ret


def huber(x: torch.Tensor, delta: float) -> torch.Tensor:
    a = x.abs()
    return torch.where(a <= delta, 0.5 * x * x, delta * (a - 0.5 * delta))


def policy_loss(logits: torch.Tensor, action: torch.Tensor, old_log_prob: torch.Tensor, advantage: torch.Tensor,
                live: torch.Tensor, clip_epsilon: float, entropy_coeff: float) -> dict[str, torch.Tensor]:
    """PPO's clipped surrogate and the entropy bonus, as masked means over live entries.

    logits [..., A]; action, old_log_prob, advantage, live [...].
    """
    log_p = torch.log_softmax(logits, -1)
    new_log_prob = log_p.gather(-1, action.unsqueeze(-1)).squeeze(-1)
    log_ratio = new_log_prob - old_log_prob
    ratio = log_ratio.exp()
    surrogate = torch.min(ratio * advantage, ratio.clamp(1 - clip_epsilon, 1 + clip_epsilon) * advantage)
    entropy = -(log_p.exp() * log_p).sum(-1)
    ent = masked_mean(entropy, live)
    with torch.no_grad():
        kl = masked_mean(-log_ratio, live)
        clipped = masked_mean(((ratio - 1).abs() > clip_epsilon).to(ratio.dtype), live)
    return {"loss_objective": -masked_mean(surrogate, live), "loss_entropy": -entropy_coeff * ent,
            "entropy": ent.detach(), "kl_approx": kl, "clip_fraction": clipped}


def value_loss(v_new: torch.Tensor, v_old: torch.Tensor, target: torch.Tensor, live: torch.Tensor,
               huber_delta: float, clip: float | None) -> torch.Tensor:
    """MAPPO's (clipped) Huber value loss, masked mean over live entries."""
    loss = huber(target - v_new, huber_delta)
    if clip is not None:
        v_clip = v_old + (v_new - v_old).clamp(-clip, clip)
        loss = torch.max(loss, huber(target - v_clip, huber_delta))
    return masked_mean(loss, live)
