"""The asynchronous Cooperative Navigation env (SPEC 7): hand-built scenes, one rule each."""
import itertools

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from spacemarl.envs import AsyncEnvConfig, AsyncSatelliteEnv, build_env, finished_episodes
from spacemarl.envs import metrics as M
from spacemarl.errors import ConfigError

FAR_GOALS = [[5.0, 5.0], [5.0, -5.0], [-5.0, 5.0], [-5.0, -5.0]]


def make(num_envs=2, seed=0, **kw):
    base = dict(n_agents=3, n_obstacles=0, episode_length=20)
    base.update(kw)
    return build_env(AsyncEnvConfig(**base), num_envs=num_envs, seed=seed)


def step(env, actions):
    act = torch.as_tensor(actions, dtype=torch.long).reshape(env.batch_size[0], env.n_agents)
    return env.step(env.full_action_spec.zero().set(("agents", "action"), act))["next"]


def scene(env, agent_pos, goals=None, agent_vel=None):
    """Reset, then place the agents (km) and their goals (far away unless given), at rest."""
    env.reset()
    b, n = env.batch_size[0], env.n_agents
    goals = FAR_GOALS[:n] if goals is None else goals
    pos = torch.as_tensor(agent_pos, dtype=torch.float32).expand(b, n, 2)
    vel = torch.zeros(b, n, 2) if agent_vel is None else torch.as_tensor(agent_vel, dtype=torch.float32)
    return env.set_physical_state(agent_pos=pos, agent_vel=vel,
                                  landmark_pos=torch.as_tensor(goals, dtype=torch.float32).expand(b, n, 2))


COMBOS = list(itertools.product(("team", "active"), ("drop", "accumulate"), ("repeated", "piecewise", "single"),
                                ("episode", "action")))


@pytest.mark.parametrize("share,between,variant,resample", COMBOS)
def test_check_env_specs(share, between, variant, resample):
    env = make(num_envs=2, share=share, between_decisions=between, reward_variant=variant, mu_resample=resample,
               n_obstacles=1, episode_length=6)
    check_env_specs(env, seed=1)
    td = env.reset()
    assert td["agents", "active"].dtype == torch.bool and td["agents", "valid"].shape == (2, 3)


def test_registered_family_and_defaults():
    cfg = AsyncEnvConfig()
    assert cfg.steps_per_episode == 125 and cfg.mu_max == 5 and cfg.max_active == 0
    env = build_env(cfg, num_envs=1)
    assert isinstance(env, AsyncSatelliteEnv)
    # arena side grows with sqrt(n / 3) (SPEC 7)
    inner = AsyncEnvConfig(n_agents=12).inner_config()
    assert inner.agent_spawn_km == pytest.approx(2.0 * cfg.agent_spawn_km)
    assert inner.target_spawn_km == pytest.approx(2.0 * cfg.target_spawn_km)
    assert AsyncEnvConfig(n_agents=12, scale_arena=False).inner_config().agent_spawn_km == cfg.agent_spawn_km


def test_hydra_option():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from spacemarl.config import register_configs
    from spacemarl.run import CONF_DIR
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = compose("config", overrides=["env=async_satellite", "env.max_active=2"])
    env_cfg = OmegaConf.to_object(cfg).env
    assert type(env_cfg) is AsyncEnvConfig and env_cfg.max_active == 2 and env_cfg.task == "rendezvous"


def test_interval_three_acts_at_multiples_of_three():
    env = make(num_envs=2, episode_length=20)
    td = scene(env, [[0.0, 0.0], [0.3, 0.0], [0.0, 0.3]])
    env.intervals[:] = torch.tensor([3, 1, 5])
    acts = [td["agents", "active"].clone()]
    for _ in range(19):
        td = step(env, torch.zeros(2, 3))
        acts.append(td["agents", "active"].clone())
    acts = torch.stack(acts, 0)  # [T, B, N]
    assert bool(td["agents", "valid"].all())
    t = torch.arange(20)
    for agent, mu in ((0, 3), (1, 1), (2, 5)):
        assert acts[:, :, agent].nonzero()[:, 0].unique().tolist() == t[t % mu == 0].tolist()


def test_inactive_agent_action_changes_nothing():
    env = make(num_envs=5, dynamics="cw")
    scene(env, [[0.3, 0.1], [-0.4, 0.2], [0.1, -0.5]], agent_vel=torch.full((5, 3, 2), 1e-4))
    env.intervals[:] = torch.tensor([3, 1, 1])
    td = step(env, torch.zeros(5, 3))  # t = 0: everyone acts; agent 0 next at t = 3
    assert td["agents", "active"][0].tolist() == [False, True, True]
    a = torch.zeros(5, 3, dtype=torch.long)
    a[:, 0] = torch.arange(5)  # agent 0 (inactive at t = 1) is given every action, world 0 the null one
    a[:, 1] = torch.arange(5)  # agent 1 (active) too
    step(env, a)
    s = env.state
    assert torch.equal(s[:, 0], s[0:1, 0].expand(5, 4))  # the same next state whatever its action
    assert not torch.allclose(s[1, 1], s[0, 1])  # an active agent's action does move it
    assert env.acc[:, 0, M.BURNS].tolist() == [0.0] * 5  # no burn counted for the ignored actions


def test_max_active_defers_longest_waiting_first():
    env = make(num_envs=1, n_agents=4, max_active=2)
    td = scene(env, [[0.0, 0.0], [0.3, 0.0], [0.0, 0.3], [0.3, 0.3]])
    env.intervals[:] = torch.tensor([1, 1, 1, 3])
    env.priority[:] = torch.tensor([3, 1, 0, 2])  # ties at t = 0: agents 2, 1, then 3, 0
    td = env.set_physical_state()  # masks again with the tie order set
    got = [td["agents", "active"][0].nonzero().squeeze(-1).tolist()]
    for _ in range(5):
        td = step(env, torch.zeros(1, 4))
        got.append(td["agents", "active"][0].nonzero().squeeze(-1).tolist())
    # t=0: all due, none waited, tie order -> 2, 1 (0, 3 deferred).  t=1: 0, 3 waited 1 step, 1, 2 due
    # now -> 0, 3.  t=2: 1, 2 waited 1, 0 due now -> 1, 2.  t=3: 0 waited 1; 1, 2 due now -> 0, then 2
    # (tie order).  t=4: 1 waited 1; 0, 2, 3 due now -> 1, then 2.  t=5: 0, 3 waited 1 -> 0, 3.
    assert got == [[1, 2], [0, 3], [1, 2], [0, 2], [1, 2], [0, 3]]


def test_f_comm_of_hand_built_episode():
    env = make(num_envs=1, dynamics="ground", episode_length=6)
    # 0-1 and 1-2 within the 0.5 km sensing radius, 0-2 not
    scene(env, [[0.0, 0.0], [0.3, 0.0], [0.6, 0.0]])
    env.intervals[:] = torch.tensor([1, 2, 3])
    outs = [step(env, torch.zeros(1, 3)) for _ in range(6)]
    metrics = finished_episodes(TensorDict({"next": torch.stack(outs, 1)}, batch_size=[1, 6]))
    # active: t0 {0,1,2}: 4 directed edges; t1 {0}: 0; t2 {0,1}: 2; t3 {0,2}: 0 (out of range);
    # t4 {0,1}: 2; t5 {0}: 0  -> 8 / (3 * 2 * 6)
    assert metrics["comm_frequency"].tolist() == pytest.approx([8 / 36])


def test_masked_graph_keeps_agent_agent_edges_of_acting_pairs_only():
    env = make(num_envs=1, dynamics="ground", n_obstacles=1)
    scene(env, [[0.0, 0.0], [0.3, 0.0], [0.6, 0.0]])
    env.state[:, -1, :2] = torch.tensor([0.1, 0.3])  # an obstacle near agents 0 and 1
    env.intervals[:] = torch.tensor([1, 2, 1])
    td = step(env, torch.zeros(1, 3))  # t = 1: agent 1 (mu 2) does not act
    assert td["agents", "active"][0].tolist() == [True, False, True]
    edge = td["agents", "edge_mask"][0]
    assert not bool(edge[1, :3].any()) and not bool(edge[:, 1].any())  # no agent-agent edge with agent 1
    assert bool(edge[1, -1]) and bool(edge[0, -1])  # agent-obstacle edges need only the radius


def test_finished_agent_has_no_edges_is_invalid_and_coasts():
    env = make(num_envs=2, dynamics="cw")
    goals = [[0.02, 0.0], [5.0, -5.0], [-5.0, 5.0]]
    scene(env, [[0.0, 0.0], [0.08, 0.0], [0.0, 0.3]], goals=goals)  # agent 1 in contact with agent 0
    env.intervals[:] = 1
    td = step(env, torch.zeros(2, 3))  # agent 0 is within its goal radius after this step
    for k in range(3):
        valid, active = td["agents", "valid"], td["agents", "active"]
        assert valid[:, 0].tolist() == [False, False] and active[:, 0].tolist() == [False, False]
        assert bool(valid[:, 1:].all()) and bool(active[:, 1:].all())
        edge = td["agents", "edge_mask"]
        assert not bool(edge[:, 0].any()) and not bool(edge[:, :, 0].any())  # no edge at all
        assert bool(edge[:, 1, 2].all())  # the others keep theirs
        # its (ignored) actions: 1..4 in world 0, null in world 1: it coasts the same
        td = step(env, torch.tensor([[k + 1, 0, 0], [0, 0, 0]]))
        assert torch.equal(env.state[0, 0], env.state[1, 0])
    assert env.acc[:, 0, M.COLL_STEPS].tolist() == [4.0, 4.0]  # it still collides
    assert env.acc[:, 0, M.BURNS].tolist() == [0.0, 0.0]


# SPEC 7 rewards on a static (ground, null actions) scene: R_j = -d_j = -1, -2, -4 every step, team -7.
# mu = 1, 2, 3 -> active t0 {0,1,2}, t1 {0}, t2 {0,1}, t3 {0,2}, t4 {0,1}, t5 {0}.
EXPECTED = {
    ("team", "drop"): [[-7, -7, -7], [-7, 0, 0], [-7, -7, 0], [-7, 0, -7], [-7, -7, 0], [-7, 0, 0]],
    ("active", "drop"): [[-7, -7, -7], [-1, 0, 0], [-3, -3, 0], [-5, 0, -5], [-3, -3, 0], [-1, 0, 0]],
    # accumulate: every valid agent receives S(t)'s sum at every step (the learner carries it to the
    # agent's previous decision: tests/training/test_groups_and_masks.py::test_gae_carries_rewards...)
    ("team", "accumulate"): [[-7, -7, -7]] * 6,
    ("active", "accumulate"): [[-7] * 3, [-1] * 3, [-3] * 3, [-5] * 3, [-3] * 3, [-1] * 3],
}


@pytest.mark.parametrize("share,between", list(EXPECTED))
def test_reward_sums(share, between):
    env = make(num_envs=1, dynamics="ground", episode_length=6, share=share, between_decisions=between)
    goals = [[1.0, 0.0], [0.3, 2.0], [0.6, -4.0]]
    scene(env, [[0.0, 0.0], [0.3, 0.0], [0.6, 0.0]], goals=goals)
    env.intervals[:] = torch.tensor([1, 2, 3])
    rewards = [step(env, torch.zeros(1, 3))["agents", "reward"][0, :, 0].tolist() for _ in range(6)]
    assert rewards == [pytest.approx(r, abs=1e-5) for r in EXPECTED[(share, between)]]


def rollout(env, steps=30, seed=3):
    g = torch.Generator().manual_seed(seed)
    td = env.reset()
    out = [td["agents"].select("active", "valid", "observation").clone()]
    for _ in range(steps):
        td = step(env, torch.randint(0, 5, (env.batch_size[0], env.n_agents), generator=g))
        out.append(td["agents"].select("active", "valid", "observation", "reward").clone())
    return out


@pytest.mark.parametrize("resample", ["episode", "action"])
def test_same_seed_same_episode(resample):
    a = rollout(make(num_envs=3, seed=7, mu_resample=resample, max_active=2))
    b = rollout(make(num_envs=3, seed=7, mu_resample=resample, max_active=2))
    c = rollout(make(num_envs=3, seed=8, mu_resample=resample, max_active=2))
    assert all((x == y).all() for x, y in zip(a, b))
    assert not all(torch.equal(x["active"], y["active"]) for x, y in zip(a, c))


@pytest.mark.parametrize("resample", ["episode", "action"])
def test_rng_state_restores_intervals(resample):
    env = make(num_envs=8, seed=1, mu_resample=resample)
    env.reset()
    state = env.get_rng_state()
    first = rollout(env, steps=10)
    mu = env.intervals.clone()
    rollout(env, steps=10)  # the stream moves on
    env.set_rng_state(state)
    again = rollout(env, steps=10)
    assert torch.equal(env.intervals, mu)
    assert all(torch.equal(x["active"], y["active"]) for x, y in zip(first, again))


def test_partial_reset():
    env = make(num_envs=2, episode_length=20)
    scene(env, [[0.0, 0.0], [0.3, 0.0], [0.0, 0.3]])
    env.intervals[:] = torch.tensor([[2, 3, 4], [2, 3, 4]])
    step(env, torch.zeros(2, 3))
    before = env.intervals[1].clone()
    td = env.reset(TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2]))
    assert env.t.tolist() == [0, 1]
    assert td["agents", "active"][0].all() and td["agents", "active"][1].tolist() == [False, False, False]
    assert torch.equal(env.intervals[1], before)
    assert bool(((env.intervals[0] >= 1) & (env.intervals[0] <= 5)).all())


@pytest.mark.parametrize("key,value,valid", [
    ("mu_max", 0, ">= 1"), ("mu_resample", "sometimes", "episode, action"), ("max_active", -1, ">= 0"),
    ("share", "all", "team, active"), ("between_decisions", "keep", "drop, accumulate"),
    ("reward_variant", "double", "repeated, piecewise, single"), ("reward_sharing", "individual", "team"),
])
def test_bad_settings_name_the_value(key, value, valid):
    with pytest.raises(ConfigError) as e:
        AsyncEnvConfig(**{key: value}).validate()
    assert f"env.{key}={value!r}" in str(e.value) and valid in str(e.value)
