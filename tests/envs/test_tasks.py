"""Tasks as files (spacemarl/envs/tasks/): the registry is the one list of tasks, and both step
backends take goals, rewards and success from the task file alone."""
import math

import pytest
import torch

from spacemarl.envs import make_env
from spacemarl.envs import tasks as T
from spacemarl.envs.config import TASKS, EnvConfig
from spacemarl.envs.tasks import Step, Task, get_task, register_task, task_names
from spacemarl.envs.tasks.rendezvous import Rendezvous
from spacemarl.errors import ConfigError

from .helpers import run_episode, step

F64 = torch.float64
BACKENDS = ("numba", "torch")


class Corner(Task):
    """A task written as a user would: one landmark, every agent's goal 0.2 km east of it plus
    0.1 km per agent index north; reward -d^2; success: all at their goals at the end."""

    name = "corner"
    episode_length = 4
    team = {"n_agents": 2, "n_obstacles": 0}

    @classmethod
    def n_landmarks(cls, n_agents):
        return 1

    def targets(self, landmarks):
        i = torch.arange(self.n, dtype=self.dtype, device=self.device)
        return landmarks + torch.stack([torch.full_like(i, 0.2), 0.1 * i], -1) / self.length_km

    def reward(self, s):
        return self.with_costs(-s.goal_dist**2, s)

    def success(self, e):
        return e.at_goal.all(-1)


@pytest.fixture
def corner(monkeypatch):
    monkeypatch.setitem(T._TASKS, "corner", Corner)  # registered for this test only
    return Corner


def test_every_list_of_tasks_is_the_registry():
    from hydra import compose, initialize_config_dir
    from hydra.core.config_store import ConfigStore

    from spacemarl.config import SETUPS
    from spacemarl.run import CONF_DIR
    assert TASKS == task_names() == tuple(T.BUILTIN_TASKS) and TASKS[:3] == ("rendezvous", "cluster", "trailing")
    assert SETUPS == {t: {"task": t, **get_task(t).team} for t in task_names()}
    repo = ConfigStore.instance().repo
    assert sorted(k[:-5] for k in repo["task"]) == sorted(task_names())
    assert sorted(k[:-5] for k in repo["setup"]) == sorted(task_names())
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        for t in task_names():
            cfg = compose(config_name="config", overrides=[f"task={t}", f"env={(get_task(t).dynamics or ['cw'])[0]}"])
            assert cfg.env.task == t
            EnvConfig(**cfg.env).validate()
    for t in task_names():
        env_cfg = EnvConfig(task=t, dynamics=(get_task(t).dynamics or ["cw"])[0])
        assert env_cfg.steps_per_episode == get_task(t).episode_length
        assert env_cfg.n_landmarks == get_task(t).n_landmarks(env_cfg.n_agents)


def test_registry_rejects_bad_tasks_with_clear_messages(corner):
    with pytest.raises(ConfigError, match=r"env.task='swarm' is not valid; choose one of: rendezvous, cluster, "
                                          r"trailing(, \w+)*, corner$"):
        get_task("swarm")
    with pytest.raises(ConfigError, match="env.task='swarm' is not valid; choose one of: .*corner"):
        EnvConfig(task="swarm").validate()
    assert register_task(Corner) is Corner  # registering the same class again is harmless
    with pytest.raises(ConfigError, match="task 'corner' is already registered"):
        register_task(type("Corner2", (Corner,), {}))
    with pytest.raises(ConfigError, match="subclass of spacemarl.envs.tasks.Task"):
        register_task(object)
    with pytest.raises(ConfigError, match="name='two words' is not valid"):
        register_task(type("Bad", (Corner,), {"name": "two words"}))
    with pytest.raises(ConfigError, match="episode_length=0 is not valid; valid: an int >= 1"):
        register_task(type("Bad", (Corner,), {"name": "bad", "episode_length": 0}))
    with pytest.raises(ConfigError, match="matching='greedy' is not valid; choose one of: fixed, hungarian"):
        register_task(type("Bad", (Corner,), {"name": "bad", "matching": "greedy"}))
    assert "bad" not in task_names()


def test_scenarios_and_dynamics_are_the_task_files():
    with pytest.raises(ConfigError, match="env.scenario='crossing' is not valid for env.task='cluster'; choose one "
                                          "of: random"):
        EnvConfig(task="cluster", scenario="crossing").validate()
    with pytest.raises(ConfigError, match="env.scenario='nope' is not valid; choose one of: random, crossing"):
        EnvConfig(scenario="nope").validate()
    with pytest.raises(ConfigError, match="env.scenario=crossing needs env.n_agents=2"):
        EnvConfig(scenario="crossing", n_agents=3).validate()


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_task_file_registered_in_one_line_runs_on_both_backends(corner, backend):
    """The Corner task above, on a hand-built scene: goals from its targets, rewards -d^2 (team sum),
    its own success test (all at their goals at the end), on both backends."""
    env = make_env("ground", "corner", n_agents=2, n_obstacles=0, num_envs=1, dtype=F64, backend=backend)
    assert env.n_entities == 3 and env.steps_per_episode == 4
    env.reset()
    env.set_physical_state(agent_pos=[[[0.2, 0.0], [0.5, 0.5]]], agent_vel=torch.zeros(1, 2, 2),
                           landmark_pos=[[[0.0, 0.0]]])
    torch.testing.assert_close(env.goal_pos[0], torch.tensor([[0.2, 0.0], [0.2, 0.1]], dtype=F64))
    outs, m = run_episode(env, lambda k: [[0, 0]])
    d1 = math.dist((0.5, 0.5), (0.2, 0.1))  # agent 1 sits still (ground, at rest), agent 0 on its goal
    for out in outs:
        torch.testing.assert_close(out["next", "agents", "reward"][0, :, 0], torch.full((2,), -d1**2, dtype=F64))
    assert float(m["success_rate"]) == 0.0 and float(m["episode_fraction"]) == (0.25 + 1.0) / 2


@pytest.mark.parametrize("backend", BACKENDS)
def test_both_backends_take_reward_goals_and_success_from_the_task_file(monkeypatch, backend):
    """Change the rendezvous file's rules at run time: every backend follows, so neither keeps a copy."""
    monkeypatch.setattr(Rendezvous, "reward", lambda self, s: 7.0 * s.burned.to(s.goal_dist.dtype))
    monkeypatch.setattr(Rendezvous, "targets", lambda self, lm: lm + 0.5)
    monkeypatch.setattr(Rendezvous, "success", lambda self, e: torch.ones_like(e.at_goal[:, 0]))
    env = make_env(n_agents=3, n_obstacles=1, num_envs=2, dtype=F64, episode_length=2, backend=backend,
                   reward_sharing="individual")
    env.reset()
    torch.testing.assert_close(env.goal_pos, env.physical_state()["landmark_pos"] + 0.5)
    td = step(env, [[1, 0, 3], [0, 0, 0]])
    torch.testing.assert_close(td["next", "agents", "reward"][..., 0],
                               torch.tensor([[7.0, 0.0, 7.0], [0.0, 0.0, 0.0]], dtype=F64))
    obs_goal = td["next", "agents", "observation"][..., 4:] + td["next", "agents", "observation"][..., 2:4]
    torch.testing.assert_close(obs_goal, env.physical_state()["landmark_pos"] + 0.5)
    td = step(env, [[0, 0, 0], [0, 0, 0]])
    success = td["next", "episode_metrics"][:, env.metric_names.index("success_rate")]
    assert torch.equal(success, torch.ones(2, dtype=F64))


def test_step_exposes_burns():
    s = Step(torch.zeros(1, 3), torch.zeros(1, 3, dtype=torch.bool), torch.zeros(1, 3, dtype=torch.bool),
             torch.zeros(1, 3), torch.tensor([[0, 2, 4]]), torch.ones(1, dtype=torch.long))
    assert s.burned.tolist() == [[False, True, True]]
