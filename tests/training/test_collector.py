"""collector.backend=process: TorchRL's Collector over 2 worker processes, same frames and layout as direct."""
from __future__ import annotations

import os

import math
import tempfile

import pytest
import torch

from spacemarl.errors import ConfigError


def _cfg(*overrides: str):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import spacemarl.run  # noqa: F401 - registers the configs
    from spacemarl.config import validate
    from spacemarl.run import CONF_DIR
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["budget=smoke", "logger=none", "logger.progress_bar=false",
                                                       *overrides])
    obj = OmegaConf.to_object(cfg)
    obj.run_dir = tempfile.mkdtemp()
    return validate(obj)


@pytest.mark.parametrize("overrides, message", [
    (["collector.workers=2"], r"collector.workers=2 needs collector.backend=process or ray"),
    (["collector.backend=threads"], r"collector.backend.*threads.*direct, process, ray"),
    (["collector.backend=process", "collector.workers=0"], r"collector.workers"),
    (["collector.backend=process", "collector.workers=3"], r"budget.num_envs=32 must be a multiple of collector.workers=3"),
    (["collector.backend=process", "collector.workers=2", "algorithm=random"], r"would be ignored: algorithm=random"),
    (["collector.backend=process", "collector.workers=2", "entry=game.table5_3"], r"would be ignored: entry=game"),
    (["collector.backend=process", "collector.ray_address=auto"], r"collector.ray_address='auto' needs collector.backend=ray"),
    (["collector.ray_address=auto"], r"needs collector.backend=ray"),
    (["collector.backend=process", "collector.workers=2", "+method=vdn"],
     r"collector.backend=process cannot collect for algorithm=vdn.*valid here: collector.backend=direct"),
    (["collector.backend=ray", "collector.workers=2", "+method=transfqmix"], r"cannot collect for algorithm=transfqmix"),
])
def test_collector_settings_that_would_be_ignored_are_errors(overrides, message):
    with pytest.raises(ConfigError, match=message):
        _cfg(*overrides)


def test_process_backend_two_workers_same_frames_trains_and_syncs_weights():
    from spacemarl.training.experiment import Experiment
    from spacemarl.training.rollout import collect
    direct = Experiment(_cfg())
    ref = collect(direct.env, direct.algorithm.collection_policy(), direct.episodes_per_iter,
                  direct.algorithm.stored_keys)
    ex = Experiment(_cfg("collector.backend=process", "collector.workers=2"))
    assert ex.frames_per_iter == direct.frames_per_iter == 32 * 2 * ex.env.steps_per_episode
    summary, frames = ex.run()  # 2 iterations of the smoke budget, each collected by the 2 workers
    assert frames == direct.iterations * direct.frames_per_iter and ex.iteration == direct.iterations
    assert math.isfinite(summary["reward"])
    # one more batch straight from the collector: collect()'s layout, whole episodes of all 32 worlds
    from spacemarl.training.collector import MultiCollector
    algo = ex.algorithm
    mc = MultiCollector(ex.cfg, ex.env, algo.collection_policy(), ex.episodes_per_iter, algo.stored_keys)
    try:
        data = mc.collect()
        assert data.batch_size == ref.batch_size and data.numel() == ex.frames_per_iter
        assert set(data.keys(True, True)) == set(ref.keys(True, True))
        for k in ref.keys(True, True):
            assert data.get(k).shape == ref.get(k).shape and data.get(k).dtype == ref.get(k).dtype, k
        assert int(data["done"].sum()) == 32 * ex.episodes_per_iter and bool(data["is_init"][:, 0].all())
        algo.update(data)  # trains on it
        # the workers act with the weights of the learner at each batch: zero logits -> uniform log-probs
        with torch.no_grad():
            for p in algo.actors.parameters():
                p.zero_()
        data = mc.collect()
        logp = data["agents", "sample_log_prob"]
        torch.testing.assert_close(logp, torch.full_like(logp, -math.log(5)))
    finally:
        mc.shutdown()


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("SPACEMARL_RAY_COLLECTOR_TEST") != "1",
                    reason="Ray collector weight sync timed out (60 s DistStore) on the loaded 2-core CI host; "
                           "run with SPACEMARL_RAY_COLLECTOR_TEST=1")
def test_ray_backend_two_workers_local_ray(monkeypatch):
    """collector.backend=ray on a local Ray (127.0.0.1, no dashboard, 2 CPUs): same frames and layout."""
    pytest.importorskip("ray")
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    from spacemarl.training.experiment import Experiment
    ex = Experiment(_cfg("collector.backend=ray", "collector.workers=2"))
    try:
        summary, frames = ex.run()
        assert frames == ex.iterations * ex.frames_per_iter and math.isfinite(summary["reward"])
    finally:
        import ray
        ray.shutdown()
