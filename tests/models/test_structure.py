"""Graph properties of the policy: two-hop locality and invariance to entity order (SPEC 4)."""
from __future__ import annotations

import pytest
import torch

from spacemarl.config import ModelConfig
from spacemarl.models import build_actor_critic
from tests.models.helpers import encoder_pair, graph_args, graph_env, rollout

# Chain scene (km, rho = 0.9): o1 -> a0 <-> a1 <-> a2 <- o0; o2 and every landmark far away.
AGENTS = [[0.0, 0.0], [0.6, 0.0], [1.2, 0.0]]
LANDMARKS = [[5.0, 5.0], [6.0, 5.0], [7.0, 5.0]]
OBSTACLES = [[1.8, 0.0], [-0.5, 0.3], [20.0, 20.0]]


@pytest.fixture(scope="module")
def scene():
    env = graph_env(num_envs=1)
    env.reset()
    torch.manual_seed(1)
    actor, _ = build_actor_critic(ModelConfig(name="graph"), obs_dim=6, n_agents=3)

    def logits(obstacles):
        td = env.set_physical_state(agent_pos=[AGENTS], agent_vel=torch.zeros(1, 3, 2), landmark_pos=[LANDMARKS],
                                    obstacle_pos=[obstacles])
        h = actor.initial_state(1, 3)
        with torch.no_grad():
            return actor.step(td["agents"], h, torch.ones(1, dtype=torch.bool))[0][0]  # [N, 5]
    return logits


def _moved(k, xy):
    obs = [list(o) for o in OBSTACLES]
    obs[k] = xy
    return obs


def _changed(a, b):
    """Which agents' logits moved (the policy head has gain 0.01: changes are ~1e-6; unmoved are exact)."""
    return ((a - b).abs().max(-1).values > 1e-8).tolist()


def test_edges_of_the_scene():
    env = graph_env(num_envs=1)
    env.reset()
    td = env.set_physical_state(agent_pos=[AGENTS], landmark_pos=[LANDMARKS], obstacle_pos=[OBSTACLES])
    m = td["agents", "edge_mask"][0]  # [N (destination), E (source)]
    edges = {(int(j), int(k)) for k, j in m.nonzero()}  # (source, destination)
    assert edges == {(1, 0), (0, 1), (2, 1), (1, 2), (6, 2), (7, 0)}


def test_two_hop_locality(scene):
    base = scene(OBSTACLES)
    # o2 is far from everyone: nobody's output changes
    assert _changed(base, scene(_moved(2, [21.0, 20.0]))) == [False, False, False]
    # o0 feeds a2 (1 hop) and a1 (2 hops), but is 3 hops from a0
    assert _changed(base, scene(_moved(0, [1.85, 0.05]))) == [False, True, True]
    # o1 feeds a0 (1 hop) and a1 (2 hops), but is 3 hops from a2
    assert _changed(base, scene(_moved(1, [-0.45, 0.35]))) == [True, True, False]


def test_entity_order_invariance():
    env = graph_env(n_agents=4, n_obstacles=3, num_envs=4)
    rollout(env, steps=3)  # agents moving
    st = env.physical_state()
    dense, ref = encoder_pair()
    p = torch.tensor([2, 0, 3, 1])  # agents together with their goals
    q = torch.tensor([1, 2, 0])  # obstacles
    td0 = env.set_physical_state(agent_pos=st["agent_pos"], agent_vel=st["agent_vel"],
                                 landmark_pos=st["landmark_pos"], obstacle_pos=st["obstacle_pos"],
                                 obstacle_vel=st["obstacle_vel"])["agents"].clone()
    td1 = env.set_physical_state(agent_pos=st["agent_pos"][:, p], agent_vel=st["agent_vel"][:, p],
                                 landmark_pos=st["landmark_pos"][:, p], obstacle_pos=st["obstacle_pos"][:, q],
                                 obstacle_vel=st["obstacle_vel"][:, q])["agents"]
    assert td0["edge_mask"].any()
    for enc in (dense, ref):
        out0, out1 = enc(*graph_args(td0)), enc(*graph_args(td1))
        torch.testing.assert_close(out1, out0[:, p], rtol=1e-5, atol=1e-5)
