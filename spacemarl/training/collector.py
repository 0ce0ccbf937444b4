"""Multi-process collection through TorchRL's ``Collector(backend=...)`` (``collector.backend=process|ray``).

The default, ``collector.backend=direct``, is :func:`spacemarl.training.rollout.collect` on the one
batched env of the experiment. With ``process`` (or ``ray``) and ``collector.workers=K``, TorchRL runs
K collectors, each over its own env of ``budget.num_envs / K`` worlds, and the batch of an iteration
is their ``K x (num_envs / K)`` worlds side by side: the same frames per iteration
(``num_envs x episodes_per_iteration x steps_per_episode``), whole episodes that start together, and
the same tensordict layout as ``collect`` returns, so that any algorithm trains on it unchanged.

* Policy: the algorithm's collection policy (a :class:`~spacemarl.training.policy.Policy`) wrapped as
  the tensordict module TorchRL calls (:class:`CollectorPolicy`). Its recurrent state stays inside
  the module (each worker steps one env, in order) and restarts where the env's ``is_init`` (TorchRL's
  ``InitTracker``) says an episode starts. Its weights are sent to the workers before every batch
  (``update_at_each_batch``): the data are on-policy, as with ``direct``.
* Randomness: worker ``i``'s env is seeded ``seed + SEED_STRIDE * (i + 1)`` and its action sampler
  from that seed, so a run is repeatable for a given ``workers``; the scenarios differ from
  ``direct``'s (other env batches), and a resumed run restarts the workers' streams from their seeds.
"""
from __future__ import annotations

import functools
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from spacemarl.errors import ConfigError

BACKENDS = ("direct", "process", "ray")
SEED_STRIDE = 1_000_003
_WORKER_SEED: list[int] = []  # set in a worker process by its env factory; seeds that worker's policy sampler


def validate_collector(cfg: Any, trains: bool, remote_collection: bool = True) -> None:
    """``collector.*`` checks: bad values and settings that would be ignored are errors. ``trains`` and
    ``remote_collection``: the algorithm's class attributes (:class:`spacemarl.algorithms.base.Algorithm`)."""
    from spacemarl.errors import check_choice, check_range
    c = cfg.collector
    check_choice("collector.backend", c.backend, BACKENDS)
    check_range("collector.workers", c.workers, 1)
    if c.backend == "direct":
        if c.workers != 1:
            raise ConfigError(f"collector.workers={c.workers} needs collector.backend=process or ray; "
                              "collector.backend=direct is one batched env in this process (workers=1)")
        if c.ray_address:
            raise ConfigError(f"collector.ray_address={c.ray_address!r} needs collector.backend=ray, "
                              f"not {c.backend}")
        return
    if c.backend == "process" and c.ray_address:
        raise ConfigError(f"collector.ray_address={c.ray_address!r} needs collector.backend=ray, not process")
    if cfg.entry != "train" or not trains:
        what = f"entry={cfg.entry}" if cfg.entry != "train" else f"algorithm={cfg.algorithm.name} (it does not train)"
        raise ConfigError(f"collector.backend={c.backend} would be ignored: {what} collects no training data; "
                          "valid here: collector.backend=direct")
    if not remote_collection:
        raise ConfigError(f"collector.backend={c.backend} cannot collect for algorithm={cfg.algorithm.name}: its "
                          "exploring policy (warm-up, epsilon schedule) is remade every iteration, and the workers "
                          "would keep the first one; valid here: collector.backend=direct")
    if cfg.budget.num_envs % c.workers:
        raise ConfigError(f"budget.num_envs={cfg.budget.num_envs} must be a multiple of collector.workers={c.workers} "
                          "(each worker steps num_envs / workers worlds)")
    if str(cfg.device) != "cpu":
        raise ConfigError(f"collector.backend={c.backend} collects on CPU workers; device={cfg.device!r} is not "
                          "supported with it; valid: device=cpu, or collector.backend=direct")


def make_worker_env(env_cfg: Any, num_envs: int, seed: int) -> Any:
    """Worker env: the experiment's env family with ``num_envs`` worlds, plus ``is_init`` (InitTracker)."""
    from torchrl.envs import InitTracker, TransformedEnv

    from spacemarl.envs import build_env
    _WORKER_SEED[:] = [seed]
    return TransformedEnv(build_env(env_cfg, num_envs=num_envs, seed=seed, device="cpu"), InitTracker())


class CollectorPolicy(nn.Module):
    """A spacemarl :class:`Policy` as a TorchRL policy (tensordict in, tensordict out).

    Writes, per agent group, what ``policy.act`` returns (``action`` and e.g. ``sample_log_prob``,
    ``actor_h``) into the step's tensordict. ``actors`` (the policy's networks, when it has them) are
    registered as submodules, so that TorchRL's weight sync sends their parameters to the workers.
    """

    def __init__(self, policy: Any):
        super().__init__()
        self.policy = policy
        self.actors = nn.ModuleDict(dict(getattr(policy, "actors", {}) or {}))
        self._state: Any = None
        gen = getattr(policy, "generator", None)
        self._gen_device = str(gen.device) if isinstance(gen, torch.Generator) else None
        self._seeded = False

    def __getstate__(self) -> dict:
        # torch.Generator does not cross process boundaries through torch's pickler: each worker makes
        # its own sampler (seeded from its env's seed, see _seed_sampler)
        state = self.__dict__.copy()
        if self._gen_device is not None:
            import copy
            state["policy"] = copy.copy(self.policy)
            state["policy"].generator = None
            state["_seeded"] = False
        return state

    def _seed_sampler(self) -> None:
        if self._seeded:
            return
        self._seeded = True
        if self._gen_device is not None and getattr(self.policy, "generator", None) is None:
            seed = (_WORKER_SEED[0] if _WORKER_SEED else 0) + 1
            self.policy.generator = torch.Generator(device=self._gen_device).manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._seed_sampler()
        b = tensordict.batch_size[0]
        is_init = tensordict.get("is_init").reshape(b)
        if self._state is None or bool(is_init.all()):
            self._state = self.policy.initial_state(tensordict)
        act, self._state = self.policy.act(tensordict, self._state, greedy=False, is_init=is_init)
        for g in act.keys():
            tensordict.get(g).update(act.get(g))
        return tensordict


class MultiCollector:
    """``collector.backend=process|ray``: TorchRL collectors over ``workers`` envs; ``collect()`` per iteration."""

    def __init__(self, cfg: Any, env: Any, policy: Any, episodes: int, keys: dict[str, list[str]]):
        from torchrl.collectors import Collector
        c = cfg.collector
        self.workers, self.keys = c.workers, keys
        self.frames = cfg.budget.num_envs * episodes * env.steps_per_episode
        self.groups = list(keys)
        self.obs_keys = {g: list(env.observation_spec[g].keys()) for g in self.groups}
        per = cfg.budget.num_envs // c.workers
        fns = [functools.partial(make_worker_env, cfg.env, per, cfg.seed + SEED_STRIDE * (i + 1))
               for i in range(c.workers)]
        self.policy = CollectorPolicy(policy)
        # total_frames: unbounded for the process backend; Ray stops at it, so a bound the run never reaches
        kwargs: dict[str, Any] = dict(frames_per_batch=self.frames, total_frames=-1 if c.backend == "process" else
                                      self.frames * 10**9, sync=True, device="cpu",
                                      storing_device="cpu", reset_at_each_iter=False, split_trajs=False)
        if c.backend == "process":
            from torchrl.weight_update import SharedMemWeightSyncScheme
            # atomic: the workers keep their own copy of the weights and take the new ones before each batch
            kwargs.update(update_at_each_batch=True, cat_results=0, use_buffers=True,
                          weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)})
        else:  # ray
            init = {"address": c.ray_address} if c.ray_address else \
                {"num_cpus": c.workers, "include_dashboard": False, "_node_ip_address": "127.0.0.1"}
            import os
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            kwargs.update(update_after_each_batch=True,
                          backend_options={"ray_init_config": init, "remote_configs": {"num_cpus": 1, "num_gpus": 0}})
        self.collector = Collector(fns, self.policy, backend=c.backend, num_collectors=c.workers, **kwargs)
        self._iter = iter(self.collector)

    def collect(self) -> TensorDict:
        """One iteration's episodes, in :func:`spacemarl.training.rollout.collect`'s layout [num_envs, T]."""
        batch = next(self._iter)
        if batch.ndim == 3:  # stacked per worker: [K, B/K, T]
            batch = batch.reshape(-1, batch.shape[-1])
        b, t = batch.shape
        nxt = batch.get("next")
        out: dict[str, Any] = {}
        for g in self.groups:
            rec = batch.get(g).exclude(*[k for k in self.obs_keys[g] if k not in self.keys[g]])
            n = rec.batch_size[-1]
            for mask in ("active", "valid"):
                if mask not in rec.keys():
                    rec.set(mask, torch.ones(b, t, n, dtype=torch.bool))
            rec.set("reward", nxt.get((g, "reward")))
            out[g] = rec
        done = nxt.get("done").reshape(b, t)
        data = TensorDict({**out, "is_init": batch.get("is_init").reshape(b, t), "done": done,
                           "terminated": nxt.get("terminated").reshape(b, t), "episode_metrics": nxt.get("episode_metrics")}, batch_size=[b, t])
        if data.numel() != self.frames or not bool(done[:, -1].all()) or not bool(data["is_init"][:, 0].all()):
            raise RuntimeError(f"collector.backend: got a batch of {data.numel()} frames (expected {self.frames}) "
                               "that does not hold whole episodes starting together")
        return data

    def shutdown(self) -> None:
        try:
            self.collector.shutdown()
        except Exception:  # noqa: BLE001 - already shut down
            pass


def make_collector(cfg: Any, env: Any, policy: Any, episodes: int, keys: dict[str, list[str]]) -> MultiCollector | None:
    """None for ``collector.backend=direct`` (the experiment calls ``rollout.collect``), else a :class:`MultiCollector`."""
    if cfg.collector.backend == "direct":
        return None
    return MultiCollector(cfg, env, policy, episodes, keys)


__all__ = ["BACKENDS", "CollectorPolicy", "MultiCollector", "make_collector", "validate_collector"]
