"""The experiment loop shared by every algorithm: collect, update, evaluate, checkpoint, log, resume.

BenchMARL's split: the :class:`Experiment` owns the env, the iteration counters, evaluation,
checkpoints and loggers; the algorithm (``spacemarl.algorithms``) owns networks and updates.
"""
from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from spacemarl.algorithms import algorithm_entry
from spacemarl.envs import build_env
from spacemarl.training.checkpoint import CHECKPOINT_NAME, check_resume_config, load_checkpoint, save_checkpoint
from spacemarl.training.collector import make_collector
from spacemarl.training.evaluation import evaluate
from spacemarl.training.loggers import make_logger
from spacemarl.training.rollout import collect


class Experiment:
    """One training run of ``cfg.algorithm`` on ``cfg.env``; ``run()`` returns (final evaluation, frames)."""

    def __init__(self, cfg: Any):
        self.cfg = cfg
        self._process_start = time.time()
        self.device = torch.device(cfg.device)
        b = cfg.budget
        self.run_dir = Path(cfg.run_dir)
        cls, _ = algorithm_entry(cfg.algorithm.name)
        self.env = build_env(cfg.env, num_envs=b.num_envs, seed=cfg.seed, device=self.device)
        torch.manual_seed(cfg.seed)
        self.algorithm = cls(cfg, self.env, self.device)
        self.trains = cls.trains
        if self.trains:
            self.episodes_per_iter = self.algorithm.episodes_per_iteration
            self.frames_per_iter = b.num_envs * self.episodes_per_iter * self.env.steps_per_episode
            self.iterations = max(1, b.total_frames // self.frames_per_iter)
        else:
            self.episodes_per_iter, self.frames_per_iter, self.iterations = 0, 0, 0
        self.iteration, self.frames, self.elapsed = 0, 0, 0.0  # elapsed: the training iterations' time
        # a resumed run's earlier sittings, in wall time up to their last checkpoint (start-up, evaluations and
        # checkpoints included; the work a killed sitting did after its last checkpoint is lost, and not counted)
        self.restored_wall = 0.0
        self.last_eval: dict = {}
        self.collector = None  # collector.backend=process|ray: made when the run starts
        if cfg.init_from:
            ck = load_checkpoint(cfg.init_from)
            self.algorithm.init_from(ck["algorithm"], cfg.init_from)
        if cfg.resume and (self.run_dir / CHECKPOINT_NAME).exists():
            ck = load_checkpoint(self.run_dir / CHECKPOINT_NAME)
            check_resume_config(ck.get("config"), asdict(cfg), self.run_dir / CHECKPOINT_NAME)
            self._restore(ck)

    # ---------------------------------------------------------------- checkpoints
    def _payload(self) -> dict:
        rng = {"torch": torch.get_rng_state(), "env": self.env.get_rng_state()}
        if self.device.type == "cuda":  # the default CUDA generator: exploration noise drawn on the GPU
            rng["cuda"] = torch.cuda.get_rng_state_all()
        return {"algorithm": self.algorithm.state_dict(), "algorithm_name": self.cfg.algorithm.name, "rng": rng,
                "counters": {"iteration": self.iteration, "frames": self.frames, "elapsed": self.elapsed,
                             "wall_s": self.restored_wall + time.time() - self._process_start},
                "last_eval": self.last_eval, "config": asdict(self.cfg)}

    def _restore(self, ck: dict) -> None:
        self.algorithm.load_state_dict(ck["algorithm"])
        torch.set_rng_state(ck["rng"]["torch"])
        if self.device.type == "cuda" and "cuda" in ck["rng"]:  # a run resumed on another device draws anew there
            torch.cuda.set_rng_state_all(ck["rng"]["cuda"])
        self.env.set_rng_state(ck["rng"]["env"])
        c = ck["counters"]
        self.iteration, self.frames, self.elapsed = c["iteration"], c["frames"], c["elapsed"]
        self.restored_wall = c.get("wall_s", self.elapsed)  # checkpoints before wall_s: the loop time only
        self.last_eval = ck.get("last_eval", {})

    # ---------------------------------------------------------------- loop
    def evaluate(self) -> dict:
        return evaluate(self.algorithm.eval_policy(), self.cfg.env, self.cfg.budget.eval_episodes, self.cfg.eval_seed,
                        self.cfg.device)

    def run(self) -> tuple[dict, int]:
        cfg = self.cfg
        if not self.trains:
            return self.evaluate(), 0
        names = self.env.metric_names
        logger = make_logger(cfg.logger.backends, self.run_dir, self.iteration if cfg.resume else None,
                             asdict(cfg), cfg.logger.wandb_project, cfg.experiment, cfg.logger.wandb_mode)
        bar = tqdm(total=self.iterations * self.frames_per_iter, initial=self.frames, unit="frame",
                   disable=not cfg.logger.progress_bar, dynamic_ncols=True, desc=cfg.algorithm.name)
        try:
            self.collector = make_collector(cfg, self.env, self.algorithm.collection_policy(), self.episodes_per_iter,
                                            self.algorithm.stored_keys)
            last_checkpoint = time.perf_counter()
            while self.iteration < self.iterations:
                t0 = time.perf_counter()
                row = self._iterate(names)
                self.elapsed += time.perf_counter() - t0
                row["time_s"] = self.elapsed
                row["fps"] = self.frames_per_iter / (time.perf_counter() - t0)
                final = self.iteration == self.iterations
                if self.iteration % cfg.budget.eval_every == 0 or final:
                    self.last_eval = self.evaluate()
                    row.update({f"eval/{k}": v for k, v in self.last_eval.items() if k in names})
                logger.log(row)
                if self._checkpoint_due(final, last_checkpoint):
                    save_checkpoint(self.run_dir / CHECKPOINT_NAME, self._payload())
                    last_checkpoint = time.perf_counter()
                bar.update(self.frames_per_iter)
                bar.set_postfix(fps=f"{row['fps']:.0f}", **{k: f"{row[f'train/{m}']:.2f}" for k, m in
                                (("success", "success_rate"), ("reward", "reward"), ("col", "collisions_per_agent"))
                                if f"train/{m}" in row})
        finally:
            if self.collector is not None:
                self.collector.shutdown()
                self.collector = None
            bar.close()
            logger.close()
        if not self.last_eval:
            self.last_eval = self.evaluate()
        return self.last_eval, self.frames

    def _checkpoint_due(self, final: bool, last_checkpoint: float) -> bool:
        """Every ``budget.checkpoint_every`` iterations, at the end, and once ``budget.checkpoint_minutes`` of
        wall time have passed since the last checkpoint (long iterations lose at most that much to a crash)."""
        b = self.cfg.budget
        overdue = b.checkpoint_minutes > 0 and time.perf_counter() - last_checkpoint >= 60.0 * b.checkpoint_minutes
        return final or overdue or self.iteration % b.checkpoint_every == 0

    def _iterate(self, names: tuple[str, ...]) -> dict:
        if self.collector is not None:
            self.algorithm.collection_policy()  # the algorithm's set-up for collecting (e.g. eval mode)
            data = self.collector.collect()
        else:
            data = collect(self.env, self.algorithm.collection_policy(), self.episodes_per_iter,
                           self.algorithm.stored_keys)
        stats = self.algorithm.update(data)
        self.iteration += 1
        self.frames += self.frames_per_iter
        ep = data.get("episode_metrics")[data.get("done")].double().mean(0)
        row = {"iteration": self.iteration, "frames": self.frames}
        row.update({f"train/{k}": float(ep[i]) for i, k in enumerate(names)})
        row.update({f"loss/{k}": v for k, v in stats.items()})
        return row
