"""Rollout collection: a fixed number of whole episodes from every world, recurrent state carried."""
from __future__ import annotations

import torch
from tensordict import TensorDict

from spacemarl.envs import SatelliteEnv


def sample_categorical(logits: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Sample from Categorical(logits) with an explicit generator (Gumbel-max)."""
    u = torch.rand(logits.shape, generator=generator, dtype=logits.dtype, device=logits.device)
    return (logits - (-(u.clamp_min(1e-20)).log()).log()).argmax(-1)


@torch.no_grad()
def collect(env: SatelliteEnv, actor, obs_keys: list[str], episodes: int, generator: torch.Generator
            ) -> TensorDict:
    """Run ``episodes`` whole episodes in every world (all worlds reset together).

    Returns a TensorDict [B, T] with the model inputs under ("agents", key), ("agents", "action"),
    ("agents", "sample_log_prob"), ("agents", "reward") [.., N, 1], ("agents", "actor_h") (the
    recurrent state *before* each step), "is_init", "done" and "episode_metrics".
    """
    b, n = env.batch_size[0], env.n_agents
    steps: list[TensorDict] = []
    for _ in range(episodes):
        td = env.reset()
        h = actor.initial_state(b, n)
        for t in range(env.steps_per_episode):
            agents = td.get("agents")
            is_init = torch.full((b,), t == 0, dtype=torch.bool)
            logits, h_new = actor.step(agents, h, is_init)
            action = sample_categorical(logits, generator)
            logp = torch.log_softmax(logits, -1).gather(-1, action.unsqueeze(-1)).squeeze(-1)
            rec = agents.select(*obs_keys).clone(False)
            rec.set("action", action)
            rec.set("sample_log_prob", logp)
            rec.set("actor_h", h)
            td.set(("agents", "action"), action)
            out = env.step(td)
            nxt = out.get("next")
            rec.set("reward", nxt.get(("agents", "reward")))
            steps.append(TensorDict({"agents": rec, "is_init": is_init, "done": nxt.get("done").squeeze(-1),
                                     "episode_metrics": nxt.get("episode_metrics")}, batch_size=[b]))
            td, h = nxt, h_new
    return torch.stack(steps, dim=1)
