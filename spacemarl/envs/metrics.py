"""SPEC 6 evaluation metrics, accumulated inside the env and emitted when an episode ends."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

METRIC_NAMES = (
    "success_rate", "success_end_rate", "episode_fraction", "collisions_per_agent",
    "collision_events_per_agent", "collision_episode_rate", "delta_v_per_agent_mps",
    "distance_per_agent_m", "burns_per_agent", "reward", "reward_per_agent", "connectivity", "comm_frequency",
)
# Per-agent accumulator channels. Counted by each step backend (geometry and goal arrival): contact
# steps, new contacts, burns, distance travelled, steps with an edge, reached (0/1), first arrival
# step (these seven by addition), the last step away from the goal; counted by the env's one scoring
# code from the task file's reward: the reward.
COLL_STEPS, COLL_EVENTS, BURNS, DISTANCE, CONNECTED, REACHED, FIRST_ARRIVAL, LAST_AWAY, REWARD = range(9)
N_ADDITIVE_BACKEND_CHANNELS = 7
N_CHANNELS = 9


def episode_metrics(acc: torch.Tensor, comm_edges: torch.Tensor, at_goal: torch.Tensor, success: torch.Tensor,
                    steps: int, delta_v_per_burn_mps: float, length_m: float) -> torch.Tensor:
    """[B, len(METRIC_NAMES)] from the per-agent accumulators ``acc`` [B, N, N_CHANNELS], the agents at
    their goals at the last step ``at_goal`` [B, N] and the task's success test ``success`` [B]."""
    n = acc.shape[1]
    reached = acc[..., REACHED] > 0
    arrival = torch.where(reached, acc[..., FIRST_ARRIVAL], torch.full_like(acc[..., 0], steps)) / steps
    coll = acc[..., COLL_STEPS]
    burns = acc[..., BURNS].mean(-1)  # non-null actions per agent (SPEC 6)
    comm = comm_edges / (n * (n - 1) * steps) if n > 1 else torch.zeros_like(comm_edges)
    out = [
        success.to(acc.dtype),
        at_goal.all(-1).to(acc.dtype),
        arrival.mean(-1),
        coll.mean(-1),
        acc[..., COLL_EVENTS].mean(-1),
        (coll.sum(-1) > 0).to(acc.dtype),
        burns * delta_v_per_burn_mps,
        acc[..., DISTANCE].mean(-1) * length_m,
        burns,
        acc[..., REWARD].sum(-1),
        acc[..., REWARD].mean(-1),
        acc[..., CONNECTED].mean(-1) / steps,
        comm,
    ]
    return torch.stack(out, -1)


def finished_episodes(td: TensorDictBase) -> dict[str, torch.Tensor]:
    """Metrics of the episodes that ended in a rollout ``td`` (any batch shape), one row per episode."""
    nxt = td["next"]
    done = nxt["done"].squeeze(-1)
    rows = nxt["episode_metrics"][done]
    return {name: rows[:, k] for k, name in enumerate(METRIC_NAMES)}


def summarise(rows: dict[str, torch.Tensor]) -> dict[str, float]:
    """Mean of every metric over episodes, plus the number of episodes."""
    out = {k: float(v.double().mean()) if v.numel() else float("nan") for k, v in rows.items()}
    out["episodes"] = int(next(iter(rows.values())).numel()) if rows else 0
    return out
