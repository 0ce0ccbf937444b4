"""Rollout collection: a fixed number of whole episodes from every world, for any agent groups."""
from __future__ import annotations

import torch
from tensordict import TensorDict

from spacemarl.training.policy import Policy


@torch.no_grad()
def collect(env, policy: Policy, episodes: int, keys: dict[str, list[str]]) -> TensorDict:
    """Run ``episodes`` whole episodes in every world (all worlds reset together).

    ``keys``: per agent group, the observation entries to record. Returns a TensorDict [B, T]
    holding per group those entries, everything the policy's ``act`` returned (``action`` and
    e.g. ``sample_log_prob``, ``actor_h``), ``reward`` [.., N, 1] and the masks ``active`` and
    ``valid`` [.., N] (all true where the env has none); plus ``is_init``, ``done``, ``terminated``
    (done for a reason other than the time limit: no bootstrap after it) and ``episode_metrics``.
    """
    b = env.batch_size[0]
    dev = env.device
    steps: list[TensorDict] = []
    for _ in range(episodes):
        td = env.reset()
        state = policy.initial_state(td)
        t = 0
        while True:
            is_init = torch.full((b,), t == 0, dtype=torch.bool, device=dev)
            act, new_state = policy.act(td, state, greedy=False, is_init=is_init)
            record = {}
            for g, ks in keys.items():
                agents = td.get(g)
                rec = agents.select(*ks).clone(False)
                n = agents.batch_size[-1]
                for mask in ("active", "valid"):
                    rec.set(mask, agents.get(mask) if mask in agents.keys() else torch.ones(b, n, dtype=torch.bool,
                                                                                         device=dev))
                rec.update(act.get(g))
                td.set((g, "action"), act.get((g, "action")))
                record[g] = rec
            nxt = env.step(td).get("next")
            for g, rec in record.items():
                rec.set("reward", nxt.get((g, "reward")))
            done = nxt.get("done").squeeze(-1)
            steps.append(TensorDict({**record, "is_init": is_init, "done": done,
                                     "terminated": nxt.get("terminated").squeeze(-1),
                                     "episode_metrics": nxt.get("episode_metrics")}, batch_size=[b]))
            td, state, t = nxt, new_state, t + 1
            if bool(done.all()):
                break
            if bool(done.any()):
                raise RuntimeError("collect() needs every world's episode to end at the same step")
    return torch.stack(steps, dim=1)
