"""bench.runner: shards, resume, slices + merge, failure policy, local process pool, outputs.

A fake pipeline (tests/runner_fakes.py) on the real shared YCB-Video ground truth exercises the runner
alone; the real pipeline is covered by tests/test_pipeline.py and tests/test_ci_regression.py.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from bench.errors import InputError
from bench.runner import RunConfig, RunFailed, merge, run
from bench.runner.merge import same_results
from bench.runner.shards import (
    guided_shard_sizes,
    make_plan,
    parse_slice,
    plan_shards,
    planned_shards,
    read_header,
    select_slice,
    shard_path,
    slice_shard_size,
)

torch.set_num_threads(1)
SHARED = Path(__file__).resolve().parents[1].parent / "shared"
YCBV = SHARED / "ycbv"
pytestmark = pytest.mark.shared  # the real YCB-Video material (skipped where it is absent)


def keyframe_list(tmp_path: Path, n: int, extra: list[str] = ()) -> Path:
    """The first ``n`` keys of the shared list, then ``extra`` keys (which must be in the data root's list)."""
    keys = (YCBV / "image_sets" / "keyframe.txt").read_text().split()[:n] + list(extra)
    path = tmp_path / "keys.txt"
    path.write_text("\n".join(keys) + "\n")
    return path


def root_with_extra_keys(tmp_path: Path, extra: list[str]) -> Path:
    """A data root that is the shared YCB-Video (data and models linked) with ``extra`` keys appended to its
    keyframe list: their meta files do not exist (unreadable frames)."""
    root = tmp_path / "ycbv_extra"
    (root / "image_sets").mkdir(parents=True)
    (root / "image_sets" / "classes.txt").write_bytes((YCBV / "image_sets" / "classes.txt").read_bytes())
    keys = (YCBV / "image_sets" / "keyframe.txt").read_text().split() + list(extra)
    (root / "image_sets" / "keyframe.txt").write_text("\n".join(keys) + "\n")
    for name in ("data", "models"):
        (root / name).symlink_to(YCBV / name)
    return root


def fake_config(keyframes: Path, **kw) -> RunConfig:
    extra = tuple(sorted(kw.pop("extra", {}).items()))
    return RunConfig(
        init="fake",
        data_root=str(kw.pop("data_root", YCBV)),
        keyframes=str(keyframes),
        abstraction="none",
        iterations=kw.pop("iterations", 3),
        shard_size=kw.pop("shard_size", 2),
        pipeline="runner_fakes:build",
        extra=extra,
        **kw,
    )


def quiet_run(config, out, **kw):
    return run(config, out, workers=kw.pop("workers", 1), progress=False, quiet=True, **kw)


def test_plan_and_slices():
    shards = plan_shards(7, 3)
    assert [(s.start, s.stop) for s in shards] == [(0, 3), (3, 6), (6, 7)]
    assert [s.index for s in select_slice(plan_shards(10, 1), (1, 3))] == [1, 4, 7]
    assert parse_slice("2/4") == (2, 4)
    for bad in ("4/4", "x/2", "1"):
        with pytest.raises(InputError, match="--shard"):
            parse_slice(bad)


def test_guided_plan_shrinks_toward_the_end():
    # the 24-frame default on 2 workers (was 6 shards of 4: the last one kept a worker busy for 4 frames alone)
    assert guided_shard_sizes(24, 2) == [6, 5, 4, 3, 2, 1, 1, 1, 1]
    assert guided_shard_sizes(3, 2) == [1, 1, 1]  # --limit 3 reaches both workers
    assert guided_shard_sizes(0, 4) == []
    for n, w in ((24, 2), (2949, 2), (7, 3), (100, 1), (1, 8)):
        sizes = guided_shard_sizes(n, w)
        assert sum(sizes) == n and max(sizes) <= 8 and sizes == sorted(sizes, reverse=True)
        assert sizes[-min(n, w) :] == [1] * min(n, w)  # every worker's last shard is one frame
    assert guided_shard_sizes(2949, 2)[:360] == [8] * 360  # long runs: the largest shards
    shards = planned_shards(make_plan(24, 2))
    assert [(s.start, s.stop) for s in shards[:3]] == [(0, 6), (6, 11), (11, 15)] and shards[-1].stop == 24
    assert [s.index for s in shards] == list(range(9))


def test_given_and_sliced_plans_are_equal_shards():
    assert make_plan(24, 2, shard_size=4) == {"n_frames": 24, "shard_size": 4, "n_shards": 6}
    assert make_plan(24, 5, sliced=True) == {"n_frames": 24, "shard_size": 8, "n_shards": 3}
    assert slice_shard_size(2949) == 8 and slice_shard_size(5) == 2 and slice_shard_size(0) == 1
    old = {"n_frames": 7, "shard_size": 3, "n_shards": 3}  # config.json of older versions
    assert planned_shards(old) == plan_shards(7, 3)
    with pytest.raises(InputError, match="plan"):
        planned_shards({"n_frames": 5, "shard_sizes": [2, 2], "n_shards": 2})


def test_default_shard_size_follows_workers_and_resume_keeps_the_plan(tmp_path):
    keys = keyframe_list(tmp_path, 5)
    cfg = fake_config(keys, shard_size=None)
    out = tmp_path / "run"
    first = quiet_run(cfg, out, workers=2)
    assert json.loads((out / "config.json").read_text())["plan"] == {
        "n_frames": 5,
        "shard_sizes": [2, 1, 1, 1],
        "n_shards": 4,
    }
    shard_path(out, 0).unlink()
    again = quiet_run(cfg, out, workers=1)  # alone it would plan shards of 3 1 1
    assert (again.shards_run, again.shards_skipped, again.shards_total) == (1, 3, 4)
    assert same_results(first.merged.instances, again.merged.instances)
    assert quiet_run(cfg, tmp_path / "one", workers=1).shards_total == 3


def test_shard_headers_record_which_process_ran_them_and_when(tmp_path):
    before = time.time()
    res = quiet_run(fake_config(keyframe_list(tmp_path, 5), shard_size=2), tmp_path / "run")
    timings = [read_header(shard_path(res.run_dir, i))["timing"] for i in range(3)]
    assert {t["pid"] for t in timings} == {os.getpid()}  # --workers 1: this process
    assert before <= timings[0]["pipeline_ready"] <= timings[0]["started"]
    assert all(t["started"] <= t["finished"] <= time.time() and t["cpu_s"] >= 0 for t in timings)
    assert [t["started"] >= u["finished"] for u, t in zip(timings, timings[1:])] == [True, True]  # in order


@pytest.mark.slow
def test_pool_counts_every_frame_and_its_worker_records_its_timing(tmp_path):
    from bench.runner.executors import LocalPool, run_local_pool

    cfg = fake_config(keyframe_list(tmp_path, 4), shard_size=1)
    common = {
        "run_dir": str(tmp_path / "run"),
        "config_dict": cfg.to_dict(),
        "run_hash": "h",
        "header": {"config_hash": "h"},
        "on_error": "skip",
    }
    ticks = []
    outcomes, failure = run_local_pool(plan_shards(4, 1), common, ticks.append, LocalPool(1, cfg.to_dict()))
    assert failure is None and sorted(o.index for o in outcomes) == [0, 1, 2, 3]
    assert sum(ticks) == 4  # also the ticks the worker had not flushed when it was stopped
    pids = {read_header(shard_path(tmp_path / "run", i))["timing"]["pid"] for i in range(4)}
    assert len(pids) == 1 and os.getpid() not in pids


def test_drain_passes_the_ticks_before_the_end_marker_and_returns_without_stop():
    import queue
    import threading

    from bench.runner.executors import END_OF_TICKS, _drain

    ticks, got, stop = queue.Queue(), [], threading.Event()
    for item in (2, 1, END_OF_TICKS, 5):
        ticks.put(item)
    drainer = threading.Thread(target=_drain, args=(ticks, got.append, stop), daemon=True)
    drainer.start()
    drainer.join(timeout=30)  # a drainer that waited for ``stop`` would still be running
    assert not drainer.is_alive() and not stop.is_set()
    assert got == [2, 1] and ticks.get_nowait() == 5  # what follows the marker is left (counted from shards)


def test_run_writes_shards_tables_and_instances(tmp_path):
    cfg = fake_config(keyframe_list(tmp_path, 5))
    res = quiet_run(cfg, tmp_path / "run")
    run_dir = res.run_dir
    assert (res.shards_run, res.shards_total) == (3, 3)
    assert sorted(p.name for p in (run_dir / "shards").iterdir()) == ["0000.parquet", "0001.parquet", "0002.parquet"]
    header = read_header(shard_path(run_dir, 1))
    assert (header["start"], header["stop"], header["abstraction"]) == (2, 4, "none")
    inst = pd.read_parquet(run_dir / "instances.parquet")
    assert inst["key"].nunique() == 5 and inst["index"].tolist() == sorted(inst["index"].tolist())
    ok, miss = inst[inst["status"] == "ok"], inst[inst["status"] == "miss"]
    assert len(ok) > 5 and (miss["class_id"] == 19).all()  # the fake init misses class 19
    assert np.isinf(miss["add_refined"]).all() and np.isnan(np.stack(miss["T_init"])).all()
    assert (ok["add_refined"] < ok["add_init"]).all()  # fake refinement halves the offset
    assert ok["rot_init_deg"].between(0, 5.01).all()
    assert ok["overlap_init_pct"].isna().all()  # no scoring renders unless asked
    T_gt = np.stack(ok["T_gt"]).reshape(-1, 4, 4)
    assert np.allclose(T_gt[:, 3], [0, 0, 0, 1])
    for part in ("init", "refined"):
        table = pd.read_csv(run_dir / part / "table.csv", comment="#")
        assert list(table.columns) == ["object", "ADD", "ADD-S", "ADD(-S)", "<2cm"]
        assert table["object"].iloc[-2:].tolist() == ["ALL", "MEAN"]
    init_all = pd.read_csv(run_dir / "init" / "table.csv", comment="#").set_index("object").loc["ALL", "ADD"]
    ref_all = pd.read_csv(run_dir / "refined" / "table.csv", comment="#").set_index("object").loc["ALL", "ADD"]
    assert ref_all > init_all
    info = json.loads((run_dir / "config.json").read_text())
    assert info["abstraction"] == "none" and info["abstraction_is_method"] is False
    assert info["plan"] == {"n_frames": 5, "shard_size": 2, "n_shards": 3}
    assert "NO refinement" in read_header(run_dir / "instances.parquet")["caption"]


def test_silhouettes_are_rendered_only_when_the_overlap_is_asked_for(tmp_path, monkeypatch):
    import runner_fakes

    calls = []
    original = runner_fakes.FakePipeline.silhouette
    monkeypatch.setattr(runner_fakes.FakePipeline, "silhouette", lambda self, *a: calls.append(1) or original(self, *a))
    keys = keyframe_list(tmp_path, 2)
    plain = quiet_run(fake_config(keys), tmp_path / "plain").merged.instances
    assert calls == [] and plain["overlap_init_pct"].isna().all()
    asked = quiet_run(fake_config(keys, overlap=True), tmp_path / "asked").merged.instances
    ok = asked["status"] == "ok"
    assert len(calls) == 2 * ok.sum() and asked.loc[ok, "overlap_init_pct"].between(0, 100).all()
    assert plain[["add_init", "adds_refined"]].equals(asked[["add_init", "adds_refined"]])


def test_resume_skips_finished_and_changed_config_refuses(tmp_path):
    keys = keyframe_list(tmp_path, 4)
    cfg = fake_config(keys)
    out = tmp_path / "run"
    first = quiet_run(cfg, out)
    shard_path(out, 1).unlink()  # as if the run died before shard 1 was written
    again = quiet_run(cfg, out)
    assert (again.shards_run, again.shards_skipped) == (1, 1)
    assert same_results(first.merged.instances, again.merged.instances)
    assert quiet_run(cfg, out, resume=False).shards_run == 2
    with pytest.raises(InputError, match="iterations: 3 -> 7"):
        quiet_run(fake_config(keys, iterations=7), out)


def test_slices_then_merge_equal_one_run(tmp_path):
    cfg = fake_config(keyframe_list(tmp_path, 5), shard_size=1)
    whole = quiet_run(cfg, tmp_path / "whole").merged
    out = tmp_path / "sliced"
    part = quiet_run(cfg, out, part=(0, 2))
    assert part.merged is None and part.shards_run == 3
    with pytest.raises(InputError, match="2 of 5 shards not finished"):
        merge(out, quiet=True)
    assert quiet_run(cfg, out, part=(1, 2)).merged is not None  # the last slice merges
    assert same_results(whole.instances, merge(out, quiet=True).instances)
    with pytest.raises(InputError, match="--out"):
        run(cfg, None, part=(0, 2), progress=False, quiet=True)


def test_failing_frames_recorded_or_stop(tmp_path):
    keys_path = keyframe_list(tmp_path, 4, extra=["0099/000001"])  # last key has no meta file
    root = root_with_extra_keys(tmp_path, ["0099/000001"])
    nan_key = keys_path.read_text().split()[2]  # frame of shard 1
    cfg = fake_config(keys_path, extra={"nan_key": nan_key}, data_root=root)
    result = quiet_run(cfg, tmp_path / "skip")
    assert (result.frames, result.frames_failed) == (5, 2)
    assert json.loads((tmp_path / "skip" / "config.json").read_text())["outcome"]["frames_failed"] == 2
    inst = result.merged.instances
    bad = inst[inst["status"] == "error"]
    assert set(bad["key"]) == {nan_key, "0099/000001"}
    assert bad.loc[bad["key"] == nan_key, "error"].str.contains("non-finite").all()
    assert bad.loc[bad["key"] == "0099/000001", "error"].str.contains("meta").all()
    assert np.isinf(bad["add_refined"]).all()
    assert (inst.loc[inst["status"] == "ok", "key"].nunique()) == 3

    out = tmp_path / "fail"
    with pytest.raises(RunFailed, match=nan_key):
        quiet_run(fake_config(keys_path, extra={"nan_key": nan_key}, data_root=root), out, on_error="fail")
    assert shard_path(out, 0).is_file()  # finished work is kept
    assert not shard_path(out, 1).exists()  # the failing shard is not marked finished


def test_local_process_pool_matches_inprocess(tmp_path):
    cfg = fake_config(keyframe_list(tmp_path, 4), shard_size=1)
    serial = quiet_run(cfg, tmp_path / "serial").merged.instances
    pooled = quiet_run(cfg, tmp_path / "pool", workers=2).merged.instances
    assert same_results(serial, pooled)
    assert not same_results(
        serial,
        quiet_run(fake_config(keyframe_list(tmp_path, 4), shard_size=1, seed=1), tmp_path / "seed1").merged.instances,
    )


@pytest.mark.slow
def test_two_workers_are_this_process_and_one_spawned_worker_each_building_once(tmp_path, monkeypatch):
    trace = tmp_path / "trace"
    monkeypatch.setenv("ARC6D_FAKE_TRACE_DIR", str(trace))
    monkeypatch.setenv("ARC6D_FAKE_SLEEP_S", "1.5")  # 15 s alone: time for the worker to start on a loaded machine
    cfg = fake_config(keyframe_list(tmp_path, 10), shard_size=1)
    res = quiet_run(cfg, tmp_path / "pool", workers=2)
    assert res.shards_run == 10 and res.merged is not None
    frames = {p.name.split("-")[1]: len(p.read_text().split()) for p in trace.glob("frames-*")}
    builds = {p.name.split("-")[1]: len(p.read_text().split()) for p in trace.glob("build-*")}
    assert str(os.getpid()) in frames and len(frames) == 2 and sum(frames.values()) == 10  # both refined
    assert builds == {pid: 1 for pid in frames}  # the worker's pipeline, built at its start, is used


def test_a_run_the_parent_finishes_alone_does_not_wait_for_a_starting_worker(tmp_path, monkeypatch):
    import time

    monkeypatch.setenv("ARC6D_FAKE_TRACE_DIR", str(tmp_path / "trace"))
    cfg = fake_config(keyframe_list(tmp_path, 2), shard_size=1)
    t0 = time.perf_counter()
    res = quiet_run(cfg, tmp_path / "pool", workers=2)
    assert res.shards_run == 2 and res.merged is not None
    frames = {p.name.split("-")[1] for p in (tmp_path / "trace").glob("frames-*")}
    if frames == {str(os.getpid())}:  # the usual case: done before the worker was ready
        assert time.perf_counter() - t0 < 30


@pytest.mark.parametrize("workers", [1, 2])
def test_frames_are_refined_with_llvmpipe_in_the_calling_thread_unless_the_user_set_it(tmp_path, monkeypatch, workers):
    trace = tmp_path / "trace"
    monkeypatch.setenv("ARC6D_FAKE_TRACE_DIR", str(trace))
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    cfg = fake_config(keyframe_list(tmp_path, 2), shard_size=1)
    quiet_run(cfg, tmp_path / "default", workers=workers)
    assert {p.name.split("-")[0] for p in trace.glob("lp*")} == {"lp0"}  # alone or beside a worker
    assert "LP_NUM_THREADS" not in os.environ  # this process's setting restored
    monkeypatch.setenv("LP_NUM_THREADS", "2")
    for p in trace.glob("lp*"):
        p.unlink()
    quiet_run(cfg, tmp_path / "user", workers=workers)
    assert {p.name.split("-")[0] for p in trace.glob("lp*")} == {"lp2"}


def test_cli_exit_status_and_summary(tmp_path, capsys):
    from bench.cli import main

    keys = keyframe_list(tmp_path, 2, extra=["0099/000001"])
    root = root_with_extra_keys(tmp_path, ["0099/000001"])
    argv = [
        "run",
        "--init",
        "fake",
        "--data-root",
        str(root),
        "--keyframes",
        str(keys),
        "--abstraction",
        "none",
        "--shard-size",
        "2",
        "--workers",
        "1",
        "--no-progress",
        "--pipeline",
        "runner_fakes:build",
    ]
    assert main(argv + ["--out", str(tmp_path / "a")]) == 4  # finished, but a frame failed
    captured = capsys.readouterr()
    out = captured.out
    assert "ADD-S MEAN" in out and "error 1" in out and "unreadable frames 1" in out
    assert "frames: 3  ok 2  failed 1" in out and "1 of 3 frame(s) failed" in captured.err
    assert main(["merge", str(tmp_path / "a")]) == 4
    assert main(argv + ["--out", str(tmp_path / "b"), "--on-error", "fail"]) == 1
    assert "0099/000001" in capsys.readouterr().err
    assert main(argv + ["--out", str(tmp_path / "a"), "--iterations", "9"]) == 2  # changed config refused
    assert "different configuration" in capsys.readouterr().err
    assert main(["merge", str(tmp_path / "b")]) == 2  # shard 1 never finished


def test_refine_preset_is_part_of_the_config_hash():
    from bench.runner.config import REFINE_PRESETS, RunConfig, config_hash
    from refiner.refine import REFINE_PRESETS as LIBRARY_PRESETS

    assert set(REFINE_PRESETS) == set(LIBRARY_PRESETS)
    default = RunConfig(init="gt", data_root="/d")
    arc6d = RunConfig(init="gt", data_root="/d", refine_preset="ray-pyramid")
    assert default.refine_preset == "rgb" and config_hash(default) != config_hash(arc6d)
    with pytest.raises(InputError, match="--refine-preset"):
        RunConfig(init="gt", data_root="/d", refine_preset="fast")
    old = RunConfig(init="gt", data_root="/d", refine_preset="arc6d")  # a deprecated alias is still accepted
    assert old.refine_preset == "arc6d"  # as given: the hash of a run made under the old name is unchanged


def test_render_detail_is_part_of_the_config_hash():
    from bench.runner.config import RunConfig, config_hash
    from refiner.presets import RENDER_DETAILS

    default = RunConfig(init="gt", data_root="/d")
    full = RunConfig(init="gt", data_root="/d", render_detail="full")
    assert default.render_detail == "lod" and set(RENDER_DETAILS) == {"lod", "full"}
    assert config_hash(default) != config_hash(full)
    assert RunConfig.from_dict(full.to_dict()) == full
    with pytest.raises(InputError, match="--render-detail"):
        RunConfig(init="gt", data_root="/d", render_detail="fine")


def test_data_root_spelling_does_not_change_the_run(tmp_path):
    """A symlinked or relative spelling of the same data root is the same run (CLI and API resume each other)."""
    from bench.runner.config import RunConfig, config_hash

    real = tmp_path / "data"
    real.mkdir()
    (tmp_path / "link").symlink_to(real)
    a = RunConfig(init="gt", data_root=str(real))
    b = RunConfig(init="gt", data_root=str(tmp_path / "link"))
    c = RunConfig(init="gt", data_root=str(tmp_path / "link" / ".." / "data"))
    assert a.data_root == b.data_root == c.data_root == str(real.resolve())
    assert config_hash(a) == config_hash(b) == config_hash(c)
    assert config_hash(RunConfig(init="gt", data_root=str(tmp_path))) != config_hash(a)


def test_refused_config_names_only_what_changed(tmp_path):
    """A changed --iterations is named alone (the pipeline's copy of it is no 'input change'); a changed input
    file is named by its entry and field."""
    from bench.runner.run import _prepare_run_dir

    def info(iterations, init_sha="a1"):
        config = {"init": "posecnn", "iterations": iterations, "refine_preset": "paper"}
        inputs = {
            "keyframes_sha256": "k",
            "init": {"name": "posecnn", "sha256": init_sha},
            "pipeline": {"abstraction": "learned", "iterations": iterations, "refine_preset": "paper"},
        }
        return {
            "config": config,
            "config_hash": f"{iterations}-{init_sha}",
            "inputs": inputs,
            "plan": {"n_frames": 1, "shard_size": 1},
        }

    _prepare_run_dir(tmp_path, info(50))
    with pytest.raises(InputError) as err:
        _prepare_run_dir(tmp_path, info(9))
    assert "iterations: 50 -> 9" in err.value.message and "input" not in err.value.message
    with pytest.raises(InputError) as err:
        _prepare_run_dir(tmp_path, info(50, init_sha="b2"))
    assert "input init changed (sha256)" in err.value.message and "iterations" not in err.value.message


def test_a_deprecated_preset_name_runs_with_a_one_line_note(tmp_path, capsys):
    from bench.cli import build_parser
    from bench.runner import config_from_args

    argv = ["run", "--init", "gt", "--data-root", str(tmp_path), "--refine-preset", "arc6d", "--abstraction", "none"]
    config = config_from_args(build_parser(argv).parse_args(argv))
    err = capsys.readouterr().err.strip().splitlines()
    assert config.refine_preset == "arc6d"
    assert err == ["bench: preset 'arc6d' is deprecated; it is 'ray-pyramid' (the same setting): use that name"]
    argv[argv.index("arc6d")] = "ray-pyramid"
    assert config_from_args(build_parser(argv).parse_args(argv)).refine_preset == "ray-pyramid"
    assert capsys.readouterr().err == ""
