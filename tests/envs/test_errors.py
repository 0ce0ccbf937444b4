import pytest

from spacemarl.envs import make_env
from spacemarl.errors import ConfigError


@pytest.mark.parametrize("kwargs,needle", [
    (dict(n_agents=0), "env.n_agents=0"),
    (dict(inclination_deg=181.0), "env.inclination_deg=181.0"),
    (dict(sensing_radius_km=-0.1), "env.sensing_radius_km=-0.1"),
    (dict(dynamics="lunar"), "ground, cw, cw_j2"),
    (dict(task="swarm"), "rendezvous, cluster, trailing"),
    (dict(info_mode="full"), "local, global, graph"),
    (dict(noise_sigma=[0.1, 0.1, 0.1, 0.1]), "noise_sigma"),
    (dict(obstacle_motion="wild"), "fixed, natural"),
    (dict(fuel_per_burn=-0.1), "env.fuel_per_burn=-0.1 is out of range; valid: >= 0"),
    (dict(fuel_per_burn=float("nan")), "env.fuel_per_burn=nan"),
])
def test_bad_values_name_key_value_and_choices(kwargs, needle):
    with pytest.raises(ConfigError, match=None) as e:
        make_env(num_envs=2, **kwargs)
    assert needle in str(e.value)


def test_unknown_setting_lists_valid_ones():
    with pytest.raises(ConfigError) as e:
        make_env(num_envs=2, sensing_raduis_km=0.5)
    assert "sensing_raduis_km" in str(e.value) and "sensing_radius_km" in str(e.value)


def test_too_many_entities_for_the_arena_is_a_clear_error():
    with pytest.raises(ConfigError) as e:
        make_env(n_agents=80, n_obstacles=3, num_envs=2)
    assert "cannot be 0.3 km apart" in str(e.value)
