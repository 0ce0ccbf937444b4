"""Batched TorchRL environments for multi-satellite control."""
from spacemarl.envs.config import EnvConfig
from spacemarl.envs.factory import env_from_config, make_env
from spacemarl.envs.graph import to_pyg_batch
from spacemarl.envs.metrics import METRIC_NAMES, finished_episodes, summarise
from spacemarl.envs.registry import build_env, env_families, register_env_family
from spacemarl.envs.satellite_env import ENTITY_TYPES, SatelliteEnv

from spacemarl.envs.async_env import AsyncEnvConfig, AsyncSatelliteEnv  # noqa: E402
from spacemarl.envs.rover_tower import RoverTowerConfig, RoverTowerEnv  # noqa: E402

register_env_family("satellite", EnvConfig, SatelliteEnv)
register_env_family("async_satellite", AsyncEnvConfig, AsyncSatelliteEnv)
register_env_family("rover_tower", RoverTowerConfig, RoverTowerEnv)

__all__ = ["EnvConfig", "make_env", "env_from_config", "SatelliteEnv", "to_pyg_batch", "METRIC_NAMES",
           "ENTITY_TYPES", "finished_episodes", "summarise", "build_env", "env_families", "register_env_family",
           "AsyncEnvConfig", "AsyncSatelliteEnv", "RoverTowerConfig", "RoverTowerEnv"]
