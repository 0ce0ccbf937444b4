"""A two-group toy env family for the learner tests: groups with different observation and action sizes.

Every step each agent sees a one-hot target (``pointers``: 2 agents, 4 targets; ``pickers``:
1 agent, 6 targets, plus a constant feature) and is rewarded 1 for choosing it. Success: the
share of correct choices over the episode (random: about 0.22; a learner gets to 1).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from spacemarl.envs import register_env_family

GROUPS = {"pointers": (2, 4, 4), "pickers": (1, 6, 7)}  # agents, actions, observation size


@dataclass
class ToyGroupsConfig:
    episode_length: int = 5

    @property
    def steps_per_episode(self) -> int:
        return self.episode_length

    def validate(self) -> "ToyGroupsConfig":
        return self

    def describe(self) -> str:
        return "toy two-group env"


class ToyGroupsEnv(EnvBase):
    metric_names = ("success_rate", "reward")

    def __init__(self, cfg: ToyGroupsConfig, num_envs: int = 8, seed: int | None = 0,
                 dtype: torch.dtype = torch.float32, device="cpu"):
        super().__init__(batch_size=torch.Size([num_envs]), device=torch.device(device))
        self.cfg, self.steps_per_episode, self.dtype = cfg, cfg.episode_length, dtype
        self._rng = torch.Generator()
        b, dev = num_envs, self.device
        obs, act, rew = {}, {}, {}
        for g, (n, k, d) in GROUPS.items():
            obs[g] = Composite(observation=Unbounded((b, n, d), dtype=dtype, device=dev), shape=(b, n), device=dev)
            act[g] = Composite(action=Categorical(k, shape=(b, n), dtype=torch.long, device=dev), shape=(b, n),
                               device=dev)
            rew[g] = Composite(reward=Unbounded((b, n, 1), dtype=dtype, device=dev), shape=(b, n), device=dev)
        self.observation_spec = Composite(**obs, episode_metrics=Unbounded((b, 2), dtype=dtype, device=dev),
                                          shape=(b,), device=dev)
        self.action_spec = Composite(**act, shape=(b,), device=dev)
        self.reward_spec = Composite(**rew, shape=(b,), device=dev)
        self.done_spec = Composite(done=Categorical(2, shape=(b, 1), dtype=torch.bool, device=dev),
                                   terminated=Categorical(2, shape=(b, 1), dtype=torch.bool, device=dev),
                                   shape=(b,), device=dev)
        self.t = 0
        self.correct = torch.zeros(b, dtype=dtype, device=dev)
        self.set_seed(0 if seed is None else seed)

    @property
    def group_map(self) -> dict[str, list[str]]:
        return {g: [f"{g}_{i}" for i in range(n)] for g, (n, _, _) in GROUPS.items()}

    def get_rng_state(self) -> torch.Tensor:
        return self._rng.get_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        self._rng.set_state(state)

    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(int(seed or 0))

    def _observe(self) -> dict:
        b, out = self.batch_size[0], {}
        self.targets = {}
        for g, (n, k, d) in GROUPS.items():
            target = torch.randint(0, k, (b, n), generator=self._rng).to(self.device)
            self.targets[g] = target
            obs = torch.zeros(b, n, d, dtype=self.dtype, device=self.device)
            obs.scatter_(-1, target.unsqueeze(-1), 1.0)
            if d > k:
                obs[..., k:] = 1.0
            out[g] = TensorDict({"observation": obs}, batch_size=[b, n])
        return out

    def _reset(self, tensordict=None, **kwargs) -> TensorDict:
        b = self.batch_size[0]
        self.t, self.correct = 0, torch.zeros(b, dtype=self.dtype, device=self.device)
        false = torch.zeros(b, 1, dtype=torch.bool, device=self.device)
        return TensorDict({**self._observe(), "episode_metrics": torch.zeros(b, 2, dtype=self.dtype, device=self.device),
                           "done": false, "terminated": false.clone()}, batch_size=[b])

    def _step(self, tensordict) -> TensorDict:
        b = self.batch_size[0]
        rewards, hits, total = {}, torch.zeros(b, dtype=self.dtype, device=self.device), 0
        for g, (n, _, _) in GROUPS.items():
            hit = (tensordict.get((g, "action")) == self.targets[g]).to(self.dtype)  # [B, n]
            rewards[g] = hit.unsqueeze(-1)
            hits += hit.sum(-1)
            total += n
        self.correct += hits / total
        self.t += 1
        done = torch.full((b, 1), self.t >= self.steps_per_episode, dtype=torch.bool, device=self.device)
        share = self.correct / self.t
        metrics = torch.stack([share, share * total], -1) if bool(done.all()) else \
            torch.zeros(b, 2, dtype=self.dtype, device=self.device)
        out = self._observe()
        for g in GROUPS:
            out[g].set("reward", rewards[g])
        return TensorDict({**out, "episode_metrics": metrics, "done": done, "terminated": done.clone()},
                          batch_size=[b])


register_env_family("toy_groups", ToyGroupsConfig, ToyGroupsEnv)
