"""Reliability: a `bench run` killed with SIGKILL after its first shard, then resumed, merges to exactly the
numbers of an uninterrupted run (timing excluded), and the same seed gives the same numbers run to run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from test_runner import YCBV, fake_config, keyframe_list, quiet_run

from bench.runner.merge import same_results
from bench.runner.shards import shard_path

pytestmark = pytest.mark.shared  # the real YCB-Video material (skipped where it is absent)

torch.set_num_threads(1)
TESTS = Path(__file__).resolve().parent


@pytest.mark.slow
def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    keys = keyframe_list(tmp_path, 6)
    out = tmp_path / "killed"
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]),
        "ARC6D_FAKE_SLEEP_S": "0.4",
    }
    cmd = [
        sys.executable,
        "-m",
        "bench.cli",
        "run",
        "--init",
        "fake",
        "--data-root",
        str(YCBV),
        "--keyframes",
        str(keys),
        "--abstraction",
        "none",
        "--iterations",
        "3",
        "--shard-size",
        "2",
        "--workers",
        "1",
        "--out",
        str(out),
        "--no-progress",
        "--pipeline",
        "runner_fakes:build",
    ]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 40
    while not shard_path(out, 0).exists():
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "no shard appeared"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "instances.parquet").exists()  # it died before finishing
    finished_before = sorted(p.name for p in (out / "shards").glob("*.parquet"))
    assert "0000.parquet" in finished_before and len(finished_before) < 3

    cfg = fake_config(keys, iterations=3, shard_size=2)
    resumed = quiet_run(cfg, out)
    assert resumed.shards_skipped == len(finished_before) and resumed.shards_run == 3 - len(finished_before)
    whole = quiet_run(cfg, tmp_path / "whole").merged.instances
    assert same_results(whole, resumed.merged.instances)
    assert same_results(whole, quiet_run(cfg, tmp_path / "again").merged.instances)  # same seed, same numbers
