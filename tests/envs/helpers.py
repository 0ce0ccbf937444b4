import torch

from spacemarl.envs import finished_episodes


def step(env, actions):
    """One env.step with the given [B, N] actions; returns the output tensordict."""
    act = torch.as_tensor(actions, dtype=torch.long).reshape(env.batch_size[0], env.n_agents)
    return env.step(env.full_action_spec.zero().set(("agents", "action"), act))


def run_episode(env, actions_fn):
    """Step until done; return (list of step outputs, metrics of the finished episodes)."""
    outs = []
    for k in range(env.steps_per_episode):
        outs.append(step(env, actions_fn(k)))
    rows = finished_episodes(torch.stack(outs, 1))
    return outs, {name: v for name, v in rows.items()}
