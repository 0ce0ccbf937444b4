"""Recurrent MAPPO with shared parameters per agent group: SpaceMARL (graph model), RMAPPO (MLP).

One update, top to bottom: critic values over the episodes -> masked GAE per group -> value
normalisation -> ``ppo_epochs`` passes over chunks of ``chunk_length`` steps (recurrent state
from the rollout at each chunk start), each a clipped-surrogate + entropy + clipped Huber value
loss over live entries only. The model comes from the ``model`` group (SPEC 5).

``fast_update`` (default) runs the same update on the fast paths: the critic pass over whole
episodes at once, no minibatch gather when there is one minibatch (the loss is a mean, the order
of its terms does not matter), Adam's batched (foreach) step, and the networks' fast paths
(:func:`spacemarl.models.set_fast_paths`).
Losses and gradients equal the reference path's (``fast_update=false``) to float rounding.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor, wait
import functools
import os
from dataclasses import asdict, dataclass
from typing import Any, Optional

import torch
from tensordict import TensorDict
from torch import nn

from spacemarl.algorithms import register_algorithm
from spacemarl.algorithms.base import Algorithm, AlgorithmConfig
from spacemarl.errors import ConfigError, check_range
from spacemarl.models import build_actor_critic, set_fast_paths
from spacemarl.training.checkpoint import load_weights
from spacemarl.training.policy import ActorPolicy, n_actions_of
from spacemarl.training.ppo_update import (TrainingError, masked_gae, masked_mean, masked_normalize, policy_loss,
                                           value_loss)
from spacemarl.training.value_norm import IdentityNormalizer, ValueNormalizer

GRAPH_KEYS = ["observation", "node_features", "node_type", "edge_mask", "edge_dist"]
MASK_KEYS = ["active", "valid"]


@dataclass
class MAPPOConfig(AlgorithmConfig):
    """Recurrent MAPPO hyperparameters (SPEC 5, thesis Appendix A)."""

    name: str = "mappo"
    lr: float = 7e-4
    adam_eps: float = 1e-5
    ppo_epochs: int = 10
    num_minibatches: int = 1
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.01
    value_loss_coeff: float = 1.0
    huber_delta: float = 10.0
    clip_value: bool = True
    max_grad_norm: float = 10.0
    gamma: float = 0.99
    gae_lambda: float = 0.95
    chunk_length: int = 10
    # Whole episodes collected in every world per iteration (all worlds reset together); the
    # rollout is episodes_per_iteration x episode length steps and chunk_length must divide it.
    episodes_per_iteration: int = 2
    value_normalization: bool = True
    # Value-normaliser moments decay by beta per sample (beta**batch per update: MAPPO's ValueNorm
    # with per_element_update=True, what our measured runs use); false: beta per update (MAPPO's default).
    value_norm_per_element: bool = True
    normalize_advantage: bool = True
    # The same update on the fast paths (module docstring); false: the reference implementation.
    fast_update: bool = True
    # true: each update step runs the critic's loss and backward on a second thread while the actor's
    # run on this one, each with half of torch's intra-op threads (the same gradients as one thread after
    # the other on half the threads, bit for bit; against all threads, to float rounding).
    # Measured end to end on 2 cores (benchmarks/train_throughput.py): 1.20x for spacemarl N = 3 with
    # the other core busy, 0.97-1.08x on a quiet host (rmappo 0.94x). false: one after the other on
    # all threads. None: true on the fast path (fast_update) when torch has >= 2 threads.
    parallel_actor_critic: Optional[bool] = None
    # true: learn from each agent's own decisions only (the env's active & valid masks: storage at
    # decision times, GAE per decision, masked losses, GRU steps at decisions; AsyncCoMARL, SPEC 7).
    # false: every agent acts and is live at every step (SPEC 7's synchronous SpaceMARL in the async
    # env; the env still ignores inactive agents' actions). The same thing on an env without masks.
    # None: the algorithm's own: spacemarl and rmappo false (the synchronous learners), mappo,
    # asynccomarl and asyncmappo true.
    decision_masks: Optional[bool] = None


SYNCHRONOUS = ("spacemarl", "rmappo")  # decision_masks=None: every agent live at every step


@functools.cache
def _second_thread() -> ThreadPoolExecutor:
    """The process's one worker thread for ``parallel_actor_critic`` (created on first use)."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="critic-update")


os.register_at_fork(after_in_child=_second_thread.cache_clear)  # a forked child has no worker thread


def decides_on_masks(a: MAPPOConfig) -> bool:
    """``a.decision_masks``, or the algorithm's own where it is None."""
    return a.name not in SYNCHRONOUS if a.decision_masks is None else bool(a.decision_masks)


def obs_keys_for(model_name: str) -> list[str]:
    return GRAPH_KEYS if model_name == "graph" else ["observation"]


def _groups(env) -> list[str]:
    return list(getattr(env, "group_map", {"agents": None}))


def node_feature_width(env: Any, group: str) -> int:
    """Width of ``group``'s graph node features in ``env`` (6, the satellite env's, without a graph)."""
    spec = env.observation_spec[group]
    return spec["node_features"].shape[-1] if "node_features" in spec.keys() else 6


@register_algorithm("mappo", MAPPOConfig)
@register_algorithm("spacemarl", MAPPOConfig)
@register_algorithm("rmappo", MAPPOConfig)
@register_algorithm("asynccomarl", MAPPOConfig)
@register_algorithm("asyncmappo", MAPPOConfig)
class MAPPO(Algorithm):
    """One actor, critic and value normaliser per agent group; one Adam over all of them."""

    def __init__(self, cfg: Any, env: Any, device: torch.device):
        super().__init__(cfg, env, device)
        a = cfg.algorithm
        self.a = a
        self.decision_masks = decides_on_masks(a)
        self.episodes_per_iteration = a.episodes_per_iteration
        self.groups = _groups(env)
        self.obs_keys = obs_keys_for(cfg.model.name)
        self.actors, self.critics, self.normalizers = nn.ModuleDict(), nn.ModuleDict(), nn.ModuleDict()
        self.obs_dims: dict[str, int] = {}
        for g in self.groups:
            obs_dim = env.observation_spec[g, "observation"].shape[-1]
            n = env.observation_spec[g, "observation"].shape[-2]
            self.obs_dims[g] = obs_dim
            actor, critic = build_actor_critic(cfg.model, obs_dim=obs_dim, n_actions=n_actions_of(env, g), n_agents=n,
                                               node_features=node_feature_width(env, g))
            set_fast_paths(actor, a.fast_update)
            set_fast_paths(critic, a.fast_update)
            actor.uses_masks = critic.uses_masks = self.decision_masks
            self.actors[g], self.critics[g] = actor.to(device), critic.to(device)
            self.normalizers[g] = (ValueNormalizer(per_element=a.value_norm_per_element) if a.value_normalization
                                   else IdentityNormalizer()).to(device)
        params = list(self.actors.parameters()) + list(self.critics.parameters())
        # foreach: the same numbers as Adam's per-parameter loop (bitwise), in a few batched ops
        self.optimizer = torch.optim.Adam(params, lr=a.lr, eps=a.adam_eps, foreach=True if a.fast_update else None)
        # what the critic reads: the observation entries, the masks and (critic_uses_action) the action
        self.critic_keys = [*self.obs_keys, *MASK_KEYS, *(["action"] if cfg.model.critic_uses_action else [])]
        # what the actor reads in the update (a subclass may add recorded entries, e.g. GCS's graph)
        self.actor_keys = [*self.obs_keys, *MASK_KEYS]
        # the agents' carried rewards: the env's rewards at valid steps between two of an agent's
        # decisions belong to the earlier decision (async env, between_decisions=accumulate)
        self.carry_rewards = bool(getattr(env, "rewards_between_decisions", False)) and self.decision_masks
        self.sample_gen = torch.Generator(device=device).manual_seed(cfg.seed + 1)
        self.minibatch_gen = torch.Generator().manual_seed(cfg.seed + 2)

    @classmethod
    def validate(cls, cfg: Any) -> None:
        a, model, info = cfg.algorithm, cfg.model.name, getattr(cfg.env, "info_mode", None)
        for key in ("lr", "clip_epsilon", "gamma", "gae_lambda"):
            check_range(f"algorithm.{key}", getattr(a, key), 0.0, 1.0, low_inclusive=False)
        for key in ("ppo_epochs", "num_minibatches", "chunk_length", "episodes_per_iteration"):
            check_range(f"algorithm.{key}", getattr(a, key), 1)
        if a.name in ("spacemarl", "asynccomarl") and model != "graph":
            raise ConfigError(f"algorithm={a.name} needs model=graph, got model={model}; "
                              "use algorithm=rmappo for model=mlp")
        if model == "graph" and info != "graph":
            raise ConfigError(f"model=graph needs info_mode=graph, got info_mode={info}; "
                              "valid with model=mlp: local, global")
        if a.name == "asyncmappo" and model != "mlp":
            raise ConfigError(f"algorithm=asyncmappo needs model=mlp, got model={model}; "
                              "use algorithm=asynccomarl for model=graph")
        if a.name == "rmappo" and model == "mlp" and info == "graph":
            raise ConfigError("algorithm=rmappo model=mlp needs info_mode=local or info_mode=global, got graph")
        steps = a.episodes_per_iteration * cfg.env.steps_per_episode
        if steps % a.chunk_length and cfg.model.recurrent:
            raise ConfigError(f"algorithm.chunk_length={a.chunk_length} must divide the rollout of "
                              f"algorithm.episodes_per_iteration={a.episodes_per_iteration} x "
                              f"{cfg.env.steps_per_episode} steps = {steps}")

    # ---------------------------------------------------------------- policies
    @property
    def stored_keys(self) -> dict[str, list[str]]:
        return {g: self.obs_keys for g in self.groups}

    def collection_policy(self) -> ActorPolicy:
        self.actors.eval()
        return ActorPolicy(dict(self.actors), self.sample_gen)

    def eval_policy(self) -> ActorPolicy:
        return ActorPolicy(dict(self.actors))

    # ---------------------------------------------------------------- update
    def update(self, data: TensorDict) -> dict[str, float]:
        a = self.a
        with torch.no_grad():
            critic_h = {g: self._values_and_targets(data, g) for g in self.groups}
        self.actors.train()
        b, t = data.batch_size
        c = a.chunk_length if self.cfg.model.recurrent else t
        chunks = data.reshape(b, t // c, c).reshape(b * (t // c), c)  # [chunks, c]
        chunk_h = {g: h.reshape(b * (t // c), *h.shape[2:]) for g, h in critic_h.items()}
        clip_groups = self.clip_groups()
        whole = a.fast_update and a.num_minibatches == 1  # one minibatch of every chunk: no gather needed
        threads = torch.get_num_threads()
        two_threads = self._two_threads(threads)
        stats: dict[str, float] = {}
        count = 0
        side_threads = max(1, threads // 2)
        if two_threads:  # the two sides split torch's intra-op threads
            torch.set_num_threads(side_threads)
        try:
            for _ in range(a.ppo_epochs):
                perm = torch.randperm(chunks.shape[0], generator=self.minibatch_gen).to(data.device)
                for idx in perm.chunk(a.num_minibatches):
                    mb = chunks if whole else chunks[idx]
                    h0 = {g: chunk_h[g] if whole else chunk_h[g][idx] for g in self.groups}
                    self.optimizer.zero_grad(set_to_none=True)
                    parts = self._losses_and_gradients(mb, h0, side_threads if two_threads else 0)
                    grad_norm = [nn.utils.clip_grad_norm_(ps, a.max_grad_norm) for ps in clip_groups][0]
                    self.optimizer.step()
                    parts["grad_norm"] = grad_norm.detach()
                    for k, v in parts.items():
                        stats[k] = stats.get(k, 0.0) + float(v)
                    count += 1
        finally:
            torch.set_num_threads(threads)
        return {k: v / count for k, v in stats.items()}

    def _losses_and_gradients(self, mb: TensorDict, h0: dict[str, torch.Tensor], side_threads: int
                              ) -> dict[str, torch.Tensor]:
        """Every group's actor and critic losses on ``mb`` and their backward passes; returns the detached parts.

        ``side_threads`` > 0: the critic side runs on a second thread, with that many intra-op threads,
        while this one runs the actor side. The two share no parameter (``_two_threads``), so every
        gradient is the one backward of the summed loss gives on ``side_threads`` threads, bit for bit
        (against all threads: to float rounding, as any change of thread count); torch releases the
        GIL inside its kernels, so the sides overlap.
        """
        def side(losses) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
            total, parts = 0.0, {}
            for out in losses():
                total = total + out.pop("total")
                for k, v in out.items():
                    parts[k] = parts.get(k, 0.0) + v.detach()
            if torch.isfinite(total):
                total.backward()
            return total.detach(), parts

        def actor_side():
            return side(lambda: [self._actor_loss(mb, g) for g in self.groups])

        def critic_side():
            if side_threads:  # a worker thread keeps its own intra-op setting
                torch.set_num_threads(side_threads)
            return side(lambda: [self._critic_loss(mb, g, h0[g]) for g in self.groups])

        if side_threads:
            critic = _second_thread().submit(critic_side)
            try:
                actor_total, actor_parts = actor_side()
            finally:
                wait([critic])  # never leave the critic side running
            critic_total, critic_parts = critic.result()
        else:
            (actor_total, actor_parts), (critic_total, critic_parts) = actor_side(), critic_side()
        parts = {**actor_parts, **critic_parts}
        if not (torch.isfinite(actor_total) and torch.isfinite(critic_total)):
            raise TrainingError(f"non-finite loss (actor {float(parts['loss_actor']):.4g}, value "
                                f"{float(parts['loss_value']):.4g}); try a smaller algorithm.lr")
        return parts

    def _two_threads(self, threads: int) -> bool:
        """Whether this update runs the actor and critic sides at once (``parallel_actor_critic``)."""
        actor = {id(p) for p in self.actors.parameters()}
        shared = [n for n, p in self.critics.named_parameters() if id(p) in actor]
        if self.a.parallel_actor_critic is None:  # the reference path (fast_update=false) stays one thread
            return self.a.fast_update and threads >= 2 and not shared
        if self.a.parallel_actor_critic and shared:
            raise ConfigError(f"algorithm.parallel_actor_critic=true needs disjoint actor and critic parameters; "
                              f"shared: {shared[:3]}; set algorithm.parallel_actor_critic=false or null")
        return bool(self.a.parallel_actor_critic)

    def clip_groups(self) -> list[list[nn.Parameter]]:
        """Parameter groups whose gradient norms are clipped separately (the first one's norm is logged)."""
        return [list(self.actors.parameters()), list(self.critics.parameters())]

    def _values_and_targets(self, data: TensorDict, g: str) -> torch.Tensor:
        """Adds (g, advantage | value_target | value_old) to ``data``; returns the critic state at chunk starts."""
        a, critic, norm = self.a, self.critics[g], self.normalizers[g]
        gd = data.get(g)
        b, t = data.batch_size
        n = gd.get("action").shape[-1]
        c = a.chunk_length if self.cfg.model.recurrent else t
        h = critic.initial_state(b, n)
        if a.fast_update:  # all steps in one pass; the chunk-start states are states after steps c-1, 2c-1, ...
            v, _, states = critic.sequence_states(gd.select(*self.critic_keys), h, data.get("is_init"))
            values_norm = v.squeeze(-1).contiguous()
            h_starts = torch.cat([h.unsqueeze(1), states[:, c - 1:t - 1:c]], 1)  # [B, T/c, N, H]
        else:
            values, starts = [], []
            for s in range(0, t, c):
                part = gd[:, s:s + c]
                starts.append(h)
                v, h = critic.sequence(part.select(*self.critic_keys), h, data.get("is_init")[:, s:s + c])
                values.append(v.squeeze(-1))
            values_norm = torch.cat(values, 1)  # [B, T, N]
            h_starts = torch.stack(starts, 1)
        live = self.live(gd)
        carry = (gd.get("valid") & ~live) if self.carry_rewards else None
        adv, ret = masked_gae(gd.get("reward").squeeze(-1), norm.denormalize(values_norm), data.get("done"), live,
                              a.gamma, a.gae_lambda, carry)
        norm.update(ret, live)
        if a.normalize_advantage:  # over all worlds, steps and live agents (MAPPO)
            adv = masked_normalize(adv, live)
        gd.set("advantage", adv)
        gd.set("value_target", norm.normalize(ret))
        gd.set("value_old", values_norm)
        return h_starts  # [B, T/c, N, H]

    def live(self, gd: TensorDict) -> torch.Tensor:
        """The entries that train [B, T, N]: valid & active (``decision_masks``), else every entry."""
        if self.decision_masks:
            return gd.get("valid") & gd.get("active")
        return torch.ones_like(gd.get("valid"))

    def _actor_loss(self, mb: TensorDict, g: str) -> dict[str, torch.Tensor]:
        """Group ``g``'s clipped surrogate and entropy bonus on ``mb`` ("total": what its actor minimises)."""
        a = self.a
        gd = mb.get(g)
        logits, _ = self.actors[g].sequence(gd.select(*self.actor_keys), gd.get("actor_h")[:, 0], mb.get("is_init"))
        pl = policy_loss(logits, gd.get("action"), gd.get("sample_log_prob"), gd.get("advantage"), self.live(gd),
                         a.clip_epsilon, a.entropy_coeff)
        return {"total": pl["loss_objective"] + pl["loss_entropy"], "loss_actor": pl["loss_objective"],
                "entropy": pl["entropy"], "kl_approx": pl["kl_approx"], "clip_fraction": pl["clip_fraction"]}

    def _critic_loss(self, mb: TensorDict, g: str, critic_h0: torch.Tensor) -> dict[str, torch.Tensor]:
        """Group ``g``'s (clipped) value loss on ``mb`` ("total": value_loss_coeff times it)."""
        a = self.a
        gd = mb.get(g)
        v_new, _ = self.critics[g].sequence(gd.select(*self.critic_keys), critic_h0, mb.get("is_init"))
        vl = value_loss(v_new.squeeze(-1), gd.get("value_old"), gd.get("value_target"), self.live(gd), a.huber_delta,
                        a.clip_epsilon if a.clip_value else None)
        return {"total": a.value_loss_coeff * vl, "loss_value": vl}

    # ---------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        return {"actor": {g: m.state_dict() for g, m in self.actors.items()},
                "critic": {g: m.state_dict() for g, m in self.critics.items()},
                "normalizer": {g: m.state_dict() for g, m in self.normalizers.items()},
                "optimizer": self.optimizer.state_dict(),
                "rng": {"sample": self.sample_gen.get_state(), "minibatch": self.minibatch_gen.get_state()},
                "model": asdict(self.cfg.model), "obs_dim": dict(self.obs_dims),
                "decision_masks": self.decision_masks}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._load_learned(state, "checkpoint")
        self.optimizer.load_state_dict(state["optimizer"])
        self.sample_gen.set_state(state["rng"]["sample"])
        self.minibatch_gen.set_state(state["rng"]["minibatch"])

    def init_from(self, state: dict[str, Any], source: str) -> None:
        """Actor, critic and value normaliser (the critic predicts in the normaliser's units)."""
        self._load_learned(state, source)

    def _load_learned(self, state: dict[str, Any], source: str) -> None:
        missing = sorted(set(self.groups) - set(state["actor"]))
        if missing:
            raise ConfigError(f"{source!r} has no networks for agent group(s) {missing}; it has {sorted(state['actor'])}")
        for g in self.groups:
            load_weights(self.actors[g], state["actor"][g], f"actor[{g}]", source)
            load_weights(self.critics[g], state["critic"][g], f"critic[{g}]", source)
            self.normalizers[g].load_state_dict(state["normalizer"][g])

    @classmethod
    def policy_from_state(cls, state: dict[str, Any], env: Any) -> ActorPolicy:
        """Greedy actors of a saved state for ``env`` (graph and local policies fit any team size)."""
        actors = {}
        for g in _groups(env):
            obs_dim = env.observation_spec[g, "observation"].shape[-1]
            if obs_dim != state["obs_dim"][g]:
                raise ConfigError(f"the checkpoint's group {g!r} was trained on observations of size "
                                  f"{state['obs_dim'][g]}, this env gives {obs_dim}; global observations fix the "
                                  "number of entities")
            n = env.observation_spec[g, "observation"].shape[-2]
            actor, _ = build_actor_critic(state["model"], obs_dim=obs_dim, n_actions=n_actions_of(env, g), n_agents=n,
                                          node_features=node_feature_width(env, g))
            actor.uses_masks = state.get("decision_masks", True)
            load_weights(actor, state["actor"][g], f"actor[{g}]", "checkpoint")
            actors[g] = actor.to(env.device).eval()
        return ActorPolicy(actors)
