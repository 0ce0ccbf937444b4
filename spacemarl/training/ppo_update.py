"""Recurrent MAPPO update on TorchRL's ClipPPOLoss: GAE, value normalisation, chunked epochs."""
from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value.functional import generalized_advantage_estimate

from spacemarl.config import AlgorithmConfig
from spacemarl.training.value_norm import ValueNormalizer


class TrainingError(RuntimeError):
    """Training cannot continue (e.g. a NaN loss); the last good checkpoint is kept."""


class _SequenceHead(nn.Module):
    """Runs a recurrent actor over [M, L] chunks for TensorDictModule (h0 = state before step 0)."""

    def __init__(self, net: nn.Module, obs_keys: list[str]):
        super().__init__()
        self.net, self.obs_keys = net, obs_keys

    def forward(self, *tensors: torch.Tensor) -> torch.Tensor:
        *obs, h, is_init = tensors
        m, length, n = obs[0].shape[:3]
        agents = TensorDict(dict(zip(self.obs_keys, obs)), batch_size=[m, length, n])
        out, _ = self.net.sequence(agents, h[:, 0], is_init)
        return out


def make_ppo_loss(actor: nn.Module, obs_keys: list[str], cfg: AlgorithmConfig) -> ClipPPOLoss:
    """ClipPPOLoss over our recurrent actor; the value loss is computed separately (MAPPO style)."""
    in_keys = [("agents", k) for k in obs_keys] + [("agents", "actor_h"), "is_init"]
    module = TensorDictModule(_SequenceHead(actor, obs_keys), in_keys=in_keys, out_keys=[("agents", "logits")])
    policy = ProbabilisticActor(module, in_keys={"logits": ("agents", "logits")}, out_keys=[("agents", "action")],
                                distribution_class=torch.distributions.Categorical, return_log_prob=False)
    loss = ClipPPOLoss(policy, None, clip_epsilon=cfg.clip_epsilon, entropy_bonus=cfg.entropy_coeff > 0,
                       entropy_coeff=cfg.entropy_coeff, critic_coeff=None,
                       normalize_advantage=False)  # normalised over the whole rollout in compute_advantages
    loss.set_keys(action=("agents", "action"), sample_log_prob=("agents", "sample_log_prob"),
                  advantage=("agents", "advantage"))
    return loss


def huber(x: torch.Tensor, delta: float) -> torch.Tensor:
    a = x.abs()
    return torch.where(a <= delta, 0.5 * x * x, delta * (a - 0.5 * delta))


@torch.no_grad()
def critic_values(critic: nn.Module, data: TensorDict, obs_keys: list[str], chunk: int) -> TensorDict:
    """Normalised values [B, T, N] and the critic's recurrent state at every chunk start."""
    b, t = data.batch_size
    n = data.get(("agents", "action")).shape[-1]
    h = critic.initial_state(b, n)
    values, h_starts = [], []
    for s in range(0, t, chunk):
        part = data[:, s:s + chunk]
        agents = part.get("agents").select(*obs_keys)
        h_starts.append(h)
        v, h = critic.sequence(agents, h, part.get("is_init"))
        values.append(v.squeeze(-1))
    return torch.cat(values, 1), torch.stack(h_starts, 1)  # [B, T, N], [B, T/chunk, N, H]


@torch.no_grad()
def compute_advantages(data: TensorDict, values_norm: torch.Tensor, normalizer: ValueNormalizer,
                       gamma: float, lam: float, normalize_advantage: bool = True) -> None:
    """Add ("agents", "advantage"), ("agents", "value_target") (normalised) and "value_old" to ``data``.

    Episode ends are terminal (as in the MAPPO and thesis code: the observation has no clock).
    """
    v = normalizer.denormalize(values_norm)  # [B, T, N]
    done = data.get("done")  # [B, T]
    nxt = torch.cat([v[:, 1:], torch.zeros_like(v[:, :1])], 1)
    r = data.get(("agents", "reward")).squeeze(-1)  # [B, T, N]
    to_time_last = lambda x: x.permute(0, 2, 1).unsqueeze(-1)  # noqa: E731  [B, N, T, 1]
    d = done.unsqueeze(1).expand(-1, v.shape[-1], -1).unsqueeze(-1)
    adv, ret = generalized_advantage_estimate(gamma, lam, to_time_last(v), to_time_last(nxt), to_time_last(r),
                                              done=d, terminated=d)
    adv, ret = adv.squeeze(-1).permute(0, 2, 1), ret.squeeze(-1).permute(0, 2, 1)
    normalizer.update(ret)
    if normalize_advantage:  # over all worlds, steps and agents (MAPPO)
        adv = (adv - adv.mean()) / (adv.std() + 1e-5)
    data.set(("agents", "advantage"), adv.unsqueeze(-1))
    data.set(("agents", "value_target"), normalizer.normalize(ret))
    data.set(("agents", "value_old"), values_norm)


def ppo_update(data: TensorDict, critic_h: torch.Tensor, actor: nn.Module, critic: nn.Module, loss: ClipPPOLoss,
               optimizer: torch.optim.Optimizer, obs_keys: list[str], cfg: AlgorithmConfig,
               generator: torch.Generator) -> dict[str, float]:
    """``ppo_epochs`` passes over the rollout cut into chunks of ``chunk_length`` steps."""
    b, t = data.batch_size
    c = cfg.chunk_length
    chunks = data.reshape(b, t // c, c).reshape(b * (t // c), c)  # [chunks, c]
    chunk_h = critic_h.reshape(b * (t // c), *critic_h.shape[2:])
    stats: dict[str, float] = {}
    count = 0
    actor_params, critic_params = list(actor.parameters()), list(critic.parameters())
    for _ in range(cfg.ppo_epochs):
        perm = torch.randperm(chunks.shape[0], generator=generator)
        for idx in perm.chunk(cfg.num_minibatches):
            mb = chunks[idx]
            out = loss(mb)
            actor_loss = out["loss_objective"] + out.get("loss_entropy", torch.zeros(()))
            agents = mb.get("agents").select(*obs_keys)
            v_new, _ = critic.sequence(agents, chunk_h[idx], mb.get("is_init"))
            v_new = v_new.squeeze(-1)
            v_old, target = mb.get(("agents", "value_old")), mb.get(("agents", "value_target"))
            if cfg.clip_value:
                v_clip = v_old + (v_new - v_old).clamp(-cfg.clip_epsilon, cfg.clip_epsilon)
                v_loss = torch.max(huber(target - v_new, cfg.huber_delta), huber(target - v_clip, cfg.huber_delta))
            else:
                v_loss = huber(target - v_new, cfg.huber_delta)
            value_loss = v_loss.mean()
            total = actor_loss + cfg.value_loss_coeff * value_loss
            if not torch.isfinite(total):
                raise TrainingError(f"non-finite loss (actor {float(actor_loss):.4g}, value {float(value_loss):.4g}); "
                                    "try a smaller algorithm.lr")
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            grad_norm = nn.utils.clip_grad_norm_(actor_params, cfg.max_grad_norm)
            nn.utils.clip_grad_norm_(critic_params, cfg.max_grad_norm)
            optimizer.step()
            for k, v in (("loss_actor", out["loss_objective"]), ("loss_value", value_loss),
                         ("entropy", out.get("entropy", torch.zeros(()))), ("kl_approx", out["kl_approx"]),
                         ("clip_fraction", out["clip_fraction"]), ("grad_norm", grad_norm)):
                stats[k] = stats.get(k, 0.0) + float(v.detach())
            count += 1
    return {k: v / count for k, v in stats.items()}
