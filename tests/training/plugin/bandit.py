"""A trivial learner, to show that an algorithm is one module plus one config: a bandit per group.

Each group keeps one vector of action logits (no observations) and moves it by REINFORCE on the
episode return. Copied into ``spacemarl/algorithms/`` by tests/training/test_new_algorithm.py.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from spacemarl.algorithms import register_algorithm
from spacemarl.algorithms.base import Algorithm, AlgorithmConfig
from spacemarl.training.policy import n_actions_of


@dataclass
class BanditConfig(AlgorithmConfig):
    name: str = "bandit"
    lr: float = 0.1
    episodes_per_iteration: int = 1


class BanditPolicy:
    def __init__(self, logits: dict[str, torch.Tensor], greedy_only: bool, generator: torch.Generator):
        self.logits, self.greedy_only, self.generator = logits, greedy_only, generator

    def initial_state(self, td):
        return None

    def act(self, td, state, greedy, is_init=None):
        out = {}
        for g, logits in self.logits.items():
            b, n = td.get((g, "observation")).shape[:2]
            if greedy or self.greedy_only:
                action = logits.argmax().expand(b, n)
            else:
                action = torch.multinomial(logits.softmax(-1), b * n, True, generator=self.generator).view(b, n)
            out[g] = {"action": action}
        return TensorDict(out, batch_size=td.batch_size), None


@register_algorithm("bandit", BanditConfig)
class Bandit(Algorithm):
    def __init__(self, cfg, env, device):
        super().__init__(cfg, env, device)
        self.episodes_per_iteration = cfg.algorithm.episodes_per_iteration
        self.logits = {g: torch.zeros(n_actions_of(env, g), requires_grad=True) for g in env.group_map}
        self.optimizer = torch.optim.SGD(list(self.logits.values()), lr=cfg.algorithm.lr)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.stored_keys = {g: [] for g in env.group_map}

    def collection_policy(self):
        return BanditPolicy(self.logits, False, self.generator)

    def eval_policy(self):
        return BanditPolicy(self.logits, True, self.generator)

    def update(self, data):
        loss = 0.0
        for g, logits in self.logits.items():
            ret = data.get((g, "reward")).squeeze(-1).sum(1)  # [B, N] episode return
            logp = torch.log_softmax(logits, -1)[data.get((g, "action"))].sum(1)
            loss = loss - ((ret - ret.mean()) * logp).mean()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return {"loss": float(loss)}

    def state_dict(self):
        return {"logits": {g: v.detach().clone() for g, v in self.logits.items()},
                "optimizer": self.optimizer.state_dict(), "generator": self.generator.get_state()}

    def load_state_dict(self, state):
        with torch.no_grad():
            for g, v in state["logits"].items():
                self.logits[g].copy_(v)
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
