"""Off-policy machinery shared by VDN, QMIX, RMADDPG, MATD3 and DGN, written once.

* :class:`OffPolicyConfig`: the common hyperparameters. Defaults are thesis Table A.2 (``A.2``)
  or, where A.2 is silent, marlbenchmark/off-policy ``offpolicy/config.py`` (``mb``).
* :class:`ScorePolicy`: per-group recurrent networks as a :class:`~spacemarl.training.policy.Policy`.
  Greedy: TorchRL's ``QValueModule`` (argmax of the scores). Exploring: epsilon-greedy through
  TorchRL's ``EGreedyModule`` (epsilon annealed linearly over collected env steps), or, for
  deterministic actors, a Gumbel sample (``explore="gumbel"``) and then epsilon-greedy.
* :class:`OffPolicyAlgorithm`: the loop every off-policy learner shares. Each iteration collects
  one episode per world; the episodes go into an :class:`~spacemarl.training.replay.EpisodeReplay`;
  the first ``warmup_episodes`` episodes are uniformly random and train nothing; afterwards one
  gradient step per ``train_interval_episodes`` collected episodes (A.2: every episode), each on
  ``batch_episodes`` whole episodes, followed by the target-network update (Polyak or hard).
  Subclasses build their networks (:meth:`build`) and implement one gradient step (:meth:`train_step`).
"""
from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import EGreedyModule, QValueModule

from spacemarl.algorithms.base import Algorithm, AlgorithmConfig
from spacemarl.errors import ConfigError, check_choice, check_range
from spacemarl.models.actor_critic import AgentNet
from spacemarl.training.decisions import decision_sums
from spacemarl.training.policy import n_actions_of, sample_categorical
from spacemarl.training.ppo_update import TrainingError
from spacemarl.training.replay import EpisodeReplay

TARGET_UPDATES = ("polyak", "hard")


@dataclass
class OffPolicyConfig(AlgorithmConfig):
    """Common off-policy hyperparameters; the source of each default is named beside it."""

    lr: float = 5e-4  # mb: --lr
    adam_eps: float = 1e-5  # A.2: optimizer eps
    weight_decay: float = 0.0  # A.2
    gamma: float = 0.99  # A.2
    max_grad_norm: float = 10.0  # A.2: gradient clip norm
    buffer_episodes: int = 5000  # A.2: buffer size
    batch_episodes: int = 32  # A.2: batch size (episodes)
    warmup_episodes: int = 5  # A.2: random episodes
    epsilon_start: float = 1.0  # A.2
    epsilon_end: float = 0.05  # A.2
    epsilon_anneal_frames: int = 50_000  # A.2: epsilon anneal time (env steps)
    train_interval_episodes: int = 1  # A.2: train interval (one gradient step per collected episode)
    target_update: str = "polyak"  # mb: --use_soft_update (true); "hard": copy every hard_update_interval
    polyak_tau: float = 0.005  # mb: --tau
    hard_update_interval_episodes: int = 200  # mb: --hard_update_interval_episode
    double_q: bool = True  # mb: --use_double_q
    reward_normalization: bool = True  # A.2 (mb: batch rewards standardised by the buffer's mean and std)
    # A.2 (mb: LayerNorm over the network's input features). It is scale-invariant per observation, so
    # on our 6-value local observation it hides the distance to the goal (a test shows it); set false
    # to keep that information.
    feature_normalization: bool = True


def epsilon_at(a: OffPolicyConfig, frames: int) -> float:
    """Linear annealing from ``epsilon_start`` to ``epsilon_end`` over ``epsilon_anneal_frames`` env steps."""
    frac = min(1.0, frames / max(1, a.epsilon_anneal_frames))
    return a.epsilon_start + frac * (a.epsilon_end - a.epsilon_start)


class ScorePolicy:
    """Per-group networks whose outputs score the discrete actions (Q-values or deterministic-actor logits).

    ``epsilon`` None: greedy (argmax). Otherwise the exploring policy: ``explore="greedy"`` takes the
    argmax, ``"gumbel"`` a Gumbel-max sample of the scores as logits (RMADDPG/MATD3's Gumbel-softmax
    actor), then each agent's action is replaced by a uniform one with probability ``epsilon``.
    """

    def __init__(self, nets: dict[str, AgentNet], n_actions: dict[str, int], epsilon: float | None = None,
                 explore: str = "greedy", generator: torch.Generator | None = None):
        self.nets, self.n_actions, self.epsilon, self.explore, self.generator = nets, n_actions, epsilon, explore, generator
        self.qvalue = {g: QValueModule(action_space="categorical", action_value_key=(g, "action_value"),
                                       out_keys=[(g, "action"), (g, "action_value"), (g, "chosen_action_value")])
                       for g in nets}
        # epsilon-greedy replacement (TorchRL draws it from the global torch RNG, which checkpoints restore)
        self.egreedy = {} if epsilon is None else {
            g: EGreedyModule(Categorical(n=k), eps_init=float(epsilon), eps_end=float(epsilon), annealing_num_steps=1,
                             action_key=(g, "action")) for g, k in n_actions.items()}

    def initial_state(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        return {g: n.initial_state(td.batch_size[0], td.get((g, "observation")).shape[1], device=td.device)
                for g, n in self.nets.items()}

    @torch.no_grad()
    def act(self, td: TensorDictBase, state: dict[str, torch.Tensor], greedy: bool,
            is_init: torch.Tensor | None = None) -> tuple[TensorDict, dict[str, torch.Tensor]]:
        if is_init is None:
            is_init = torch.zeros(td.batch_size[0], dtype=torch.bool, device=td.device)
        out, new_state = TensorDict({}, batch_size=td.batch_size, device=td.device), {}
        for g, net in self.nets.items():
            scores, new_state[g] = net.step(td.get(g), state[g], is_init)
            if greedy or self.epsilon is None or self.explore == "greedy":
                work = TensorDict({g: {"action_value": scores}}, batch_size=td.batch_size, device=td.device)
                action = self.qvalue[g](work).get((g, "action"))
            else:
                action = sample_categorical(scores, self.generator)
            if not greedy and self.epsilon is not None:
                work = TensorDict({g: {"action": action}}, batch_size=td.batch_size, device=td.device)
                action = self.egreedy[g].to(action.device)(work).get((g, "action"))
            out.set(g, TensorDict({"action": action}, batch_size=action.shape, device=td.device))
        return out, new_state


class UniformPolicy:
    """Uniform random actions for the warm-up episodes (global torch RNG, restored on resume)."""

    def __init__(self, n_actions: dict[str, int]):
        self.n_actions = n_actions

    def initial_state(self, td: TensorDictBase) -> None:
        return None

    def act(self, td: TensorDictBase, state: None, greedy: bool, is_init: torch.Tensor | None = None
            ) -> tuple[TensorDict, None]:
        out = TensorDict({}, batch_size=td.batch_size, device=td.device)
        for g, k in self.n_actions.items():
            b, n = td.get((g, "observation")).shape[:2]
            out.set(g, TensorDict({"action": torch.randint(0, k, (b, n), device=td.device)}, batch_size=[b, n]))
        return out, None


class FeatureNormMLP(AgentNet):
    """Recurrent MLP on the agent's observation, LayerNorm on the input when ``feature_norm`` (marlbenchmark)."""

    def __init__(self, obs_dim: int, out_dim: int, hidden: int = 64, recurrent: bool = True, feature_norm: bool = True,
                 head_gain: float = 0.01):
        super().__init__(obs_dim, out_dim, hidden, recurrent, head_gain)
        self.norm = nn.LayerNorm(obs_dim) if feature_norm else nn.Identity()

    def features(self, agents) -> torch.Tensor:
        return self.norm(agents["observation"])


class OffPolicyAlgorithm(Algorithm):
    """The shared loop (module docstring). Subclasses set ``explore`` and implement :meth:`build`,
    :meth:`acting_nets` and :meth:`train_step`; everything in ``self.online`` gets a target copy."""

    explore = "greedy"
    bootstraps_at_decisions = False  # True: y = r + gamma Q at the agent's next decision (decision_rewards)
    # the exploring policy is remade every iteration (warm-up, then the epsilon schedule): no remote workers
    remote_collection = False
    stored_obs_keys = ("observation",)

    def __init__(self, cfg: Any, env: Any, device: torch.device):
        super().__init__(cfg, env, device)
        a = cfg.algorithm
        self.a = a
        self.groups = list(getattr(env, "group_map", {"agents": None}))
        self.n_actions = {g: n_actions_of(env, g) for g in self.groups}
        self.n_agents = {g: env.observation_spec[g, "observation"].shape[-2] for g in self.groups}
        self.obs_dims = {g: env.observation_spec[g, "observation"].shape[-1] for g in self.groups}
        self.n_worlds = env.batch_size[0]
        # async env (SPEC 7, between_decisions=accumulate): rewards between decisions go to the earlier one
        self.rewards_between_decisions = bool(getattr(env, "rewards_between_decisions", False))
        self.online = nn.ModuleDict()
        self.build(env)
        self.online.to(device)
        self.target = copy.deepcopy(self.online).requires_grad_(False)
        self.buffer = EpisodeReplay(a.buffer_episodes, a.batch_episodes, seed=cfg.seed + 3, device=device)
        self.explore_gen = torch.Generator(device=device).manual_seed(cfg.seed + 1)
        self.frames = self.episodes = self.updates = 0
        self._collecting_randomly = True

    # ---------------------------------------------------------------- to implement
    def build(self, env: Any) -> None:
        """Create the networks in ``self.online`` and the optimiser(s) (use :meth:`adam`)."""
        raise NotImplementedError

    def acting_nets(self, which: nn.ModuleDict) -> dict[str, AgentNet]:
        """The per-group networks whose outputs score the actions (Q-networks or actors) in ``which``."""
        raise NotImplementedError

    def train_step(self, batch: TensorDict) -> dict[str, torch.Tensor]:
        """One gradient step on ``batch`` [batch_episodes, T] (use :meth:`optimize`); returns statistics."""
        raise NotImplementedError

    # ---------------------------------------------------------------- shared pieces
    @classmethod
    def validate(cls, cfg: Any) -> None:
        a = cfg.algorithm
        check_range("algorithm.lr", a.lr, 0.0, 1.0, low_inclusive=False)
        check_range("algorithm.gamma", a.gamma, 0.0, 1.0)
        check_range("algorithm.polyak_tau", a.polyak_tau, 0.0, 1.0, low_inclusive=False)
        for key in ("epsilon_start", "epsilon_end"):
            check_range(f"algorithm.{key}", getattr(a, key), 0.0, 1.0)
        for key in ("buffer_episodes", "batch_episodes", "train_interval_episodes", "hard_update_interval_episodes",
                    "epsilon_anneal_frames"):
            check_range(f"algorithm.{key}", getattr(a, key), 1)
        check_range("algorithm.warmup_episodes", a.warmup_episodes, 0)
        check_choice("algorithm.target_update", a.target_update, TARGET_UPDATES)
        if a.epsilon_end > a.epsilon_start:
            raise ConfigError(f"algorithm.epsilon_end={a.epsilon_end} must not exceed algorithm.epsilon_start="
                              f"{a.epsilon_start}: epsilon anneals downwards")
        if cfg.budget.num_envs % a.train_interval_episodes:
            raise ConfigError(f"algorithm.train_interval_episodes={a.train_interval_episodes} must divide "
                              f"budget.num_envs={cfg.budget.num_envs} (episodes collected per iteration)")
        if cfg.model.name != "mlp":
            raise ConfigError(f"algorithm={a.name} builds its own networks from model=mlp's settings, got "
                              f"model={cfg.model.name}; use model=mlp")
        if cfg.model.feature_normalization:
            raise ConfigError(f"model.feature_normalization is not read by algorithm={a.name}; its input LayerNorm "
                              "is algorithm.feature_normalization")
        if cfg.model.actor_sharing != "shared":
            raise ConfigError(f"model.actor_sharing={cfg.model.actor_sharing!r} is not read by algorithm={a.name} "
                              "(one network per agent group); valid: shared")

    def adam(self, params) -> torch.optim.Adam:
        return torch.optim.Adam(list(params), lr=self.a.lr, eps=self.a.adam_eps, weight_decay=self.a.weight_decay)

    def optimize(self, loss: torch.Tensor, optimizer: torch.optim.Optimizer, params: list[torch.Tensor],
                 what: str, max_norm: float | None = None) -> torch.Tensor:
        """Backward, clip to ``max_norm`` (default ``max_grad_norm``), step; a non-finite loss is a clear
        error. Returns the grad norm."""
        if not torch.isfinite(loss):
            raise TrainingError(f"non-finite {what} loss ({float(loss.detach()):.4g}); try a smaller algorithm.lr")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = nn.utils.clip_grad_norm_(params, self.a.max_grad_norm if max_norm is None else max_norm)
        optimizer.step()
        return norm.detach()

    def received(self, gd: TensorDictBase) -> torch.Tensor:
        """[E, T, N]: where an agent receives a reward. Every valid step of a synchronous env; in an async
        env only its decisions (``valid & active``), unless the env gives rewards between decisions
        (``rewards_between_decisions``: every valid step, carried to the earlier decision)."""
        valid = gd.get("valid")
        return valid if self.rewards_between_decisions else valid & gd.get("active")

    def _decision_sums(self, gd: TensorDictBase) -> torch.Tensor:
        """Raw per-decision rewards [E, T, N] of ``gd`` (:func:`~spacemarl.training.decisions.decision_sums`)."""
        return decision_sums(gd.get("reward").squeeze(-1), self.received(gd), gd.get("valid") & gd.get("active"))

    def reward_sample(self, gd: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """(rewards, mask) [E, T, N] that the buffer's moments are taken over: the rewards this learner
        trains on. Per decision (:meth:`decision_rewards`) when it bootstraps at decisions and the env
        gives rewards between them, else per received step."""
        if self.bootstraps_at_decisions and self.rewards_between_decisions:
            return self._decision_sums(gd), gd.get("valid") & gd.get("active")
        return gd.get("reward").squeeze(-1), self.received(gd)

    def _standardise(self, r: torch.Tensor, g: str) -> torch.Tensor:
        if not self.a.reward_normalization:
            return r
        mean, std = self.buffer.reward_moments(g)
        return (r - mean) / (std + 1e-6)

    def rewards(self, gd: TensorDictBase, g: str) -> torch.Tensor:
        """Per-agent rewards [E, T, N] of a sampled batch, standardised by the buffer's moments over the
        received rewards (A.2), and 0 where none is received (a standardised 0 would be a reward)."""
        r = self._standardise(gd.get("reward").squeeze(-1), g)
        return torch.where(self.received(gd), r, torch.zeros_like(r))

    def decision_rewards(self, gd: TensorDictBase, g: str) -> torch.Tensor:
        """Per-agent rewards [E, T, N] of each decision, for learners that bootstrap from an agent's next
        decision (:func:`~spacemarl.training.decisions.at_next_decision`, ``bootstraps_at_decisions``): :meth:`rewards`, or, when the env
        gives rewards between decisions, the semi-MDP reward (as MAPPO's ``masked_gae`` carry): the reward
        at the decision plus those received before the agent's next one, undiscounted, standardised as a
        whole by the moments of those sums. Rewards before an agent's first decision belong to none."""
        if not self.rewards_between_decisions:
            return self.rewards(gd, g)
        live = gd.get("valid") & gd.get("active")
        r = self._standardise(self._decision_sums(gd), g)
        return torch.where(live, r, torch.zeros_like(r))

    @staticmethod
    def bootstrap_masks(batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """(continues, has_target) [E, T] for TD targets y = r + gamma * continues * Q(t+1).

        ``continues`` is 0 after a termination (no future). An episode cut by the time limit
        (done, not terminated) would bootstrap from the observation after its last step, which
        the replay does not hold: ``has_target`` is False there and that step leaves the loss.
        """
        done, term = batch.get("done"), batch.get("terminated")
        return (~term).to(torch.get_default_dtype()), ~(done & ~term)

    @staticmethod
    def next_step(x: torch.Tensor) -> torch.Tensor:
        """x [E, T, ...] shifted one step back in time (entry t holds t+1); the last step gets zeros."""
        return torch.cat([x[:, 1:], torch.zeros_like(x[:, :1])], 1)

    @staticmethod
    def sequence_of(net: AgentNet, gd: TensorDictBase, is_init: torch.Tensor) -> torch.Tensor:
        """``net``'s outputs over whole episodes [E, T, N, D] from a zero state."""
        n = gd.batch_size[-1]
        out, _ = net.sequence(gd, net.initial_state(gd.batch_size[0], n), is_init)
        return out

    def update_targets(self) -> None:
        a = self.a
        if a.target_update == "polyak":
            with torch.no_grad():
                online, target = list(self.online.parameters()), list(self.target.parameters())
                torch._foreach_lerp_(target, online, a.polyak_tau)
        elif self.updates % a.hard_update_interval_episodes == 0:
            self.target.load_state_dict(self.online.state_dict())

    def updates_due(self, episodes: int, steps: int) -> int:
        """Gradient steps after collecting ``episodes`` episodes of ``steps`` steps (``self.frames`` already
        counts them): one per ``train_interval_episodes`` episodes (A.2)."""
        return episodes // self.a.train_interval_episodes

    # ---------------------------------------------------------------- Algorithm interface
    @property
    def stored_keys(self) -> dict[str, list[str]]:
        return {g: list(self.stored_obs_keys) for g in self.groups}

    def collection_policy(self):
        self._collecting_randomly = self.episodes < self.a.warmup_episodes
        if self._collecting_randomly:
            return UniformPolicy(self.n_actions)
        return ScorePolicy(self.acting_nets(self.online), self.n_actions, epsilon_at(self.a, self.frames),
                           self.explore, self.explore_gen)

    def eval_policy(self) -> ScorePolicy:
        return ScorePolicy(self.acting_nets(self.online), self.n_actions)

    def update(self, data: TensorDict) -> dict[str, float]:
        b, t = data.batch_size
        keep = [(g, k) for g in self.groups for k in (*self.stored_obs_keys, "action", "reward", "valid", "active")]
        self.buffer.extend(data.select(*keep, "is_init", "done", "terminated"), self.groups, self.reward_sample)
        self.episodes += b
        self.frames += b * t
        stats: dict[str, float] = {"epsilon": 1.0 if self._collecting_randomly else epsilon_at(self.a, self.frames - b * t),
                                   "buffer_episodes": float(len(self.buffer))}
        if self._collecting_randomly:
            return stats
        n_updates = self.updates_due(b, t)
        sums: dict[str, float] = {}
        for _ in range(n_updates):
            out = self.train_step(self.buffer.sample())
            self.updates += 1
            self.update_targets()
            for k, v in out.items():
                sums[k] = sums.get(k, 0.0) + float(v)
        stats.update({k: v / n_updates for k, v in sums.items()})
        return stats

    def state_dict(self) -> dict[str, Any]:
        return {"online": self.online.state_dict(), "target": self.target.state_dict(),
                "optimizers": {k: o.state_dict() for k, o in self.optimizers().items()},
                "buffer": self.buffer.state_dict(), "rng": {"explore": self.explore_gen.get_state()},
                "counters": {"frames": self.frames, "episodes": self.episodes, "updates": self.updates},
                "model": asdict(self.cfg.model), "obs_dim": dict(self.obs_dims), "n_actions": dict(self.n_actions),
                "algorithm": asdict(self.a)}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """The optimisers by name (checkpointed)."""
        return {"optimizer": self.optimizer}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        for k, o in self.optimizers().items():
            o.load_state_dict(state["optimizers"][k])
        self.buffer.load_state_dict(state["buffer"])
        self.explore_gen.set_state(state["rng"]["explore"])
        c = state["counters"]
        self.frames, self.episodes, self.updates = c["frames"], c["episodes"], c["updates"]

    def init_from(self, state: dict[str, Any], source: str) -> None:
        """Online and target networks from another run (transfer); buffer, counters and optimisers start fresh."""
        from spacemarl.training.checkpoint import load_weights
        if "online" not in state:
            raise ConfigError(f"{source!r} was not written by an off-policy learner (it has {sorted(state)})")
        load_weights(self.online, state["online"], "networks", source)
        self.target.load_state_dict(self.online.state_dict())

    @classmethod
    def policy_from_state(cls, state: dict[str, Any], env: Any) -> ScorePolicy:
        """The greedy policy of a saved state, rebuilt on ``env`` (same observation sizes)."""
        from types import SimpleNamespace

        from spacemarl.config import ModelConfig
        from spacemarl.training.checkpoint import load_weights
        groups = list(getattr(env, "group_map", {"agents": None}))
        for g in groups:
            obs_dim = env.observation_spec[g, "observation"].shape[-1]
            if obs_dim != state["obs_dim"].get(g):
                raise ConfigError(f"the checkpoint's group {g!r} was trained on observations of size "
                                  f"{state['obs_dim'].get(g)}, this env gives {obs_dim}")
        from spacemarl.algorithms import algorithm_entry
        _, config_cls = algorithm_entry(state["algorithm"]["name"])
        fake = SimpleNamespace(algorithm=config_cls(**state["algorithm"]), model=ModelConfig(**state["model"]), seed=0,
                               budget=SimpleNamespace(num_envs=env.batch_size[0]))
        self = cls(fake, env, env.device)
        load_weights(self.online, state["online"], "networks", "checkpoint")
        return self.eval_policy()
