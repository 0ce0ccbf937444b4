"""Hand-built Rover-Tower scenes shared by the Rover-Tower tests: env constructors, one-step helpers,
the fixed pairing and far-away landmarks."""
import torch

from spacemarl.envs import RoverTowerConfig, build_env
from spacemarl.envs import rover_tower as RT

N = 4
MSG = RT.N_MESSAGES
THR = 0.1725
EM = {name: k for k, name in enumerate(RT.METRIC_NAMES)}


def make(num_envs=2, seed=0, **kw):
    return build_env(RoverTowerConfig(**kw), num_envs=num_envs, seed=seed)


def step(env, rovers=0, towers=0):
    """One step with the given rover and tower actions ([B, n] or a scalar); returns ``next``."""
    b, n = env.batch_size[0], env.n_pairs
    td = env.full_action_spec.zero()
    td.set(("rovers", "action"), torch.as_tensor(rovers, dtype=torch.long).expand(b, n).clone())
    td.set(("towers", "action"), torch.as_tensor(towers, dtype=torch.long).expand(b, n).clone())
    return env.step(td)["next"]


def rover_parts(obs, n=N):
    """(tower one-hot, message, pos, vel) of a rover observation [..., n + 9]."""
    return obs[..., :n], obs[..., n:n + MSG], obs[..., n + MSG:n + MSG + 2], obs[..., n + MSG + 2:]


def scene(env, **kw):
    """Reset, then place the world: a fixed pairing (tower i -> rover PERM[i]) unless given."""
    env.reset()
    kw.setdefault("tower_rover", torch.tensor(PERM))
    return env.set_state(**kw)


PERM = [2, 0, 3, 1]  # tower i's rover
FAR = torch.tensor([[5.0, 5.0], [5.0, -5.0], [-5.0, 5.0], [-5.0, -5.0], [6.0, 6.0], [-6.0, -6.0]])


def step_single(env, rovers=0, towers=0):
    """One step of a ``groups=single`` env: the rovers' actions, then the towers', in one group."""
    b, n = env.batch_size[0], env.n_pairs
    act = torch.cat([torch.as_tensor(rovers, dtype=torch.long).expand(b, n),
                     torch.as_tensor(towers, dtype=torch.long).expand(b, n)], 1)
    td = env.full_action_spec.zero()
    td.set(("agents", "action"), act)
    return env.step(td)["next"]
