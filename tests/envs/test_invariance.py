"""Permutation equivariance, partial resets, seeding, reset separations."""
import pytest
import torch

from spacemarl.envs import make_env

from .helpers import step

F64 = torch.float64


def test_permuting_entities_permutes_graph_features():
    env = make_env("cw", n_agents=3, n_obstacles=3, num_envs=4, seed=5, dtype=F64)
    env.reset()
    ps = {k: v.clone() for k, v in env.physical_state().items()}
    ps["agent_vel"] = torch.randn(4, 3, 2, dtype=F64) * 1e-4
    td = env.set_physical_state(agent_pos=ps["agent_pos"], agent_vel=ps["agent_vel"],
                                landmark_pos=ps["landmark_pos"], obstacle_pos=ps["obstacle_pos"])
    pa, po = torch.tensor([2, 0, 1]), torch.tensor([1, 2, 0])
    env2 = make_env("cw", n_agents=3, n_obstacles=3, num_envs=4, seed=5, dtype=F64)
    env2.reset()
    td2 = env2.set_physical_state(agent_pos=ps["agent_pos"][:, pa], agent_vel=ps["agent_vel"][:, pa],
                                  landmark_pos=ps["landmark_pos"][:, pa], obstacle_pos=ps["obstacle_pos"][:, po])
    ent = torch.cat([pa, 3 + pa, 6 + po])  # new entity k is old entity ent[k]
    f1, f2 = td["agents", "node_features"], td2["agents", "node_features"]
    assert torch.allclose(f2, f1[:, pa][:, :, ent], atol=1e-12)
    m1, m2 = td["agents", "edge_mask"], td2["agents", "edge_mask"]
    assert torch.equal(m2, m1[:, pa][:, :, ent])
    assert torch.allclose(td2["agents", "observation"], td["agents", "observation"][:, pa])


def test_partial_reset_leaves_other_worlds_untouched():
    env = make_env("cw", n_agents=3, num_envs=6, seed=0)
    env.reset()
    for _ in range(3):
        step(env, torch.randint(0, 5, (6, 3)))
    before = env.state.clone()
    t_before = env.t.clone()
    mask = torch.tensor([True, False, True, False, False, False]).unsqueeze(-1)
    td = env.reset(env.full_done_spec.zero().set("_reset", mask))
    keep = ~mask.squeeze(-1)
    assert torch.equal(env.state[keep], before[keep])
    assert torch.equal(env.t[keep], t_before[keep]) and bool((env.t[~keep] == 0).all())
    assert not torch.equal(env.state[~keep], before[~keep])
    assert bool((env.state[~keep][:, :3, 2:] == 0).all())  # reset agents start at rest
    assert td["agents", "observation"].shape == (6, 3, 6)


def test_auto_reset_through_step_and_maybe_reset():
    env = make_env("cw", n_agents=2, num_envs=3, seed=0, episode_length=4)
    td = env.reset()
    ends = 0
    for _ in range(9):
        td.set(("agents", "action"), torch.zeros(3, 2, dtype=torch.long))
        out, td = env.step_and_maybe_reset(td)
        ends += int(out["next", "done"].sum())
    assert ends == 2 * 3 and bool((env.t == 1).all())


def test_same_seed_same_rollout_and_different_seed_differs():
    def rollout(seed):
        env = make_env("cw", "cluster", n_agents=3, num_envs=5, seed=seed, noise_sigma=[0.1, 0.2])
        g = torch.Generator().manual_seed(1)
        td = env.reset()
        outs = []
        for _ in range(40):
            td.set(("agents", "action"), torch.randint(0, 5, (5, 3), generator=g))
            out, td = env.step_and_maybe_reset(td)
            outs.append(out)
        return torch.stack(outs)
    a, b, c = rollout(7), rollout(7), rollout(8)
    assert (a == b).all()
    assert not torch.equal(a["agents", "observation"], c["agents", "observation"])


@pytest.mark.parametrize("n_agents,n_obstacles", [(3, 3), (10, 3), (5, 8)])
def test_reset_keeps_minimum_separations(n_agents, n_obstacles):
    env = make_env("cw", n_agents=n_agents, n_obstacles=n_obstacles, num_envs=2000, seed=1)
    env.reset()
    ps = env.physical_state()
    g, o, a = ps["landmark_pos"], ps["obstacle_pos"], ps["agent_pos"]
    eye = lambda k: torch.eye(k, dtype=torch.bool)  # noqa: E731
    assert float(torch.cdist(g, g).masked_fill(eye(g.shape[1]), 9).min()) >= 0.3
    assert float(torch.cdist(g, o).min()) >= 0.3
    assert float(torch.cdist(a, a).masked_fill(eye(a.shape[1]), 9).min()) >= 0.2
    assert float(torch.cdist(a, o).min()) >= 0.2
    assert float(a.abs().max()) <= 1.0 and float(g.abs().max()) <= 0.8
