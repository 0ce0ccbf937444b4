"""Recurrent MAPPO with shared parameters: SpaceMARL (graph model) and RMAPPO (MLP baselines).

The loop: collect whole episodes from every world -> critic values -> GAE -> PPO epochs over
chunks -> log, evaluate every ``budget.eval_every`` iterations, checkpoint atomically.
"""
from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import torch
from tqdm import tqdm

from spacemarl.algorithms import register_algorithm
from spacemarl.config import RunConfig
from spacemarl.envs import METRIC_NAMES, SatelliteEnv, env_from_config
from spacemarl.models import build_actor_critic
from spacemarl.training.checkpoint import CHECKPOINT_NAME, load_checkpoint, load_weights, save_checkpoint
from spacemarl.training.evaluation import evaluate
from spacemarl.training.loggers import make_logger
from spacemarl.training.policy import GreedyActorPolicy
from spacemarl.training.ppo_update import compute_advantages, critic_values, make_ppo_loss, ppo_update
from spacemarl.training.rollout import collect
from spacemarl.training.value_norm import IdentityNormalizer, ValueNormalizer

GRAPH_KEYS = ["observation", "node_features", "node_type", "edge_mask", "edge_dist"]


def obs_keys_for(model_name: str) -> list[str]:
    return GRAPH_KEYS if model_name == "graph" else ["observation"]


class MAPPOTrainer:
    """One training run; ``run()`` returns (final evaluation summary, frames)."""

    def __init__(self, cfg: RunConfig):
        self.cfg = cfg
        a, b = cfg.algorithm, cfg.budget
        self.run_dir = Path(cfg.run_dir)
        self.env: SatelliteEnv = env_from_config(cfg.env, num_envs=b.num_envs, seed=cfg.seed, device=cfg.device)
        self.episodes_per_iter = a.episodes_per_iteration
        self.frames_per_iter = b.num_envs * self.episodes_per_iter * self.env.steps_per_episode
        self.iterations = max(1, b.total_frames // self.frames_per_iter)
        self.obs_keys = obs_keys_for(cfg.model.name)
        obs_dim = self.env.observation_spec["agents", "observation"].shape[-1]
        torch.manual_seed(cfg.seed)
        self.actor, self.critic = build_actor_critic(cfg.model, obs_dim=obs_dim, n_agents=self.env.n_agents)
        params = list(self.actor.parameters()) + list(self.critic.parameters())
        self.optimizer = torch.optim.Adam(params, lr=a.lr, eps=a.adam_eps)
        self.normalizer = (ValueNormalizer(per_element=a.value_norm_per_element) if a.value_normalization
                           else IdentityNormalizer())
        self.loss = make_ppo_loss(self.actor, self.obs_keys, a)
        self.sample_gen = torch.Generator().manual_seed(cfg.seed + 1)
        self.minibatch_gen = torch.Generator().manual_seed(cfg.seed + 2)
        self.iteration, self.frames, self.elapsed = 0, 0, 0.0
        self.last_eval: dict = {}
        if cfg.init_from:
            self._init_from(cfg.init_from)
        if cfg.resume and (self.run_dir / CHECKPOINT_NAME).exists():
            self._restore(load_checkpoint(self.run_dir / CHECKPOINT_NAME))

    # ---------------------------------------------------------------- checkpoints
    def _payload(self) -> dict:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "optimizer": self.optimizer.state_dict(), "normalizer": self.normalizer.state_dict(),
                "rng": {"torch": torch.get_rng_state(), "env": self.env._rng.get_state(),
                        "sample": self.sample_gen.get_state(), "minibatch": self.minibatch_gen.get_state()},
                "counters": {"iteration": self.iteration, "frames": self.frames, "elapsed": self.elapsed},
                "last_eval": self.last_eval, "config": asdict(self.cfg),
                "model": asdict(self.cfg.model), "obs_dim": self.env.observation_spec["agents", "observation"].shape[-1]}

    def _restore(self, ck: dict) -> None:
        load_weights(self.actor, ck["actor"], "actor", str(self.run_dir))
        load_weights(self.critic, ck["critic"], "critic", str(self.run_dir))
        self.optimizer.load_state_dict(ck["optimizer"])
        self.normalizer.load_state_dict(ck["normalizer"])
        torch.set_rng_state(ck["rng"]["torch"])
        self.env._rng.set_state(ck["rng"]["env"])
        self.sample_gen.set_state(ck["rng"]["sample"])
        self.minibatch_gen.set_state(ck["rng"]["minibatch"])
        c = ck["counters"]
        self.iteration, self.frames, self.elapsed = c["iteration"], c["frames"], c["elapsed"]
        self.last_eval = ck.get("last_eval", {})

    def _init_from(self, path: str) -> None:
        """Start from a saved actor, critic and value normaliser (the critic predicts in its normalised units)."""
        ck = load_checkpoint(path)
        load_weights(self.actor, ck["actor"], "actor", path)
        load_weights(self.critic, ck["critic"], "critic", path)
        self.normalizer.load_state_dict(ck["normalizer"])

    # ---------------------------------------------------------------- loop
    def evaluate(self) -> dict:
        policy = GreedyActorPolicy(self.actor)
        return evaluate(policy, self.cfg.env, self.cfg.budget.eval_episodes, self.cfg.eval_seed, self.cfg.device)

    def run(self) -> tuple[dict, int]:
        cfg = self.cfg
        logger = make_logger(cfg.logger.backends, self.run_dir, self.iteration if cfg.resume else None,
                             asdict(cfg), cfg.logger.wandb_project, cfg.experiment, cfg.logger.wandb_mode)
        bar = tqdm(total=self.iterations * self.frames_per_iter, initial=self.frames, unit="frame",
                   disable=not cfg.logger.progress_bar, dynamic_ncols=True, desc=cfg.algorithm.name)
        try:
            while self.iteration < self.iterations:
                t0 = time.perf_counter()
                row = self._iterate()
                self.elapsed += time.perf_counter() - t0
                row["time_s"] = self.elapsed
                row["fps"] = self.frames_per_iter / (time.perf_counter() - t0)
                final = self.iteration == self.iterations
                if self.iteration % cfg.budget.eval_every == 0 or final:
                    self.last_eval = self.evaluate()
                    row.update({f"eval/{k}": v for k, v in self.last_eval.items() if k in METRIC_NAMES})
                logger.log(row)
                if self.iteration % cfg.budget.checkpoint_every == 0 or final:
                    save_checkpoint(self.run_dir / CHECKPOINT_NAME, self._payload())
                bar.update(self.frames_per_iter)
                bar.set_postfix(fps=f"{row['fps']:.0f}", success=f"{row['train/success_rate']:.2f}",
                                reward=f"{row['train/reward']:.1f}", col=f"{row['train/collisions_per_agent']:.2f}")
        finally:
            bar.close()
            logger.close()
        if not self.last_eval:
            self.last_eval = self.evaluate()
        return self.last_eval, self.frames

    def _iterate(self) -> dict:
        a = self.cfg.algorithm
        self.actor.eval()
        data = collect(self.env, self.actor, self.obs_keys, self.episodes_per_iter, self.sample_gen)
        values, critic_h = critic_values(self.critic, data, self.obs_keys, a.chunk_length)
        compute_advantages(data, values, self.normalizer, a.gamma, a.gae_lambda, a.normalize_advantage)
        self.actor.train()
        stats = ppo_update(data, critic_h, self.actor, self.critic, self.loss, self.optimizer, self.obs_keys, a,
                           self.minibatch_gen)
        self.iteration += 1
        self.frames += self.frames_per_iter
        done = data.get("done")
        ep = data.get("episode_metrics")[done].double().mean(0)
        row = {"iteration": self.iteration, "frames": self.frames}
        row.update({f"train/{k}": float(ep[i]) for i, k in enumerate(METRIC_NAMES)})
        row.update({f"loss/{k}": v for k, v in stats.items()})
        return row


@register_algorithm("spacemarl")
class SpaceMARL(MAPPOTrainer):
    """Graph-transformer recurrent MAPPO (thesis chapter 3)."""


@register_algorithm("rmappo")
class RMAPPO(MAPPOTrainer):
    """Recurrent MAPPO with MLP actor/critic on local or global observations (thesis table 3.1)."""


