"""bench.runner on the Ray executor (a local ``ray.init(num_cpus=1)``); skipped only where ray is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from test_runner import fake_config, keyframe_list, quiet_run

from bench.runner import run
from bench.runner.merge import same_results

pytestmark = pytest.mark.shared  # the real YCB-Video material (skipped where it is absent)

torch.set_num_threads(1)
TESTS = Path(__file__).resolve().parent


@pytest.mark.slow
def test_ray_executor_matches_inprocess(tmp_path):
    ray = pytest.importorskip("ray")
    cfg = fake_config(keyframe_list(tmp_path, 3), shard_size=1)
    serial = quiet_run(cfg, tmp_path / "serial").merged.instances
    path = os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH", "")) if p)
    ray.init(
        num_cpus=1,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": path, "PYOPENGL_PLATFORM": "egl"}},
    )
    try:
        res = run(cfg, tmp_path / "ray", executor="ray", progress=False, quiet=True)
    finally:
        ray.shutdown()
    assert res.shards_run == 3
    assert same_results(serial, res.merged.instances)
