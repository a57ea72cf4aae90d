"""Reliability beyond `bench run`: merge, report, cache, training and basin keep the promises of `bench run`
(no silent wrong numbers, no data loss, one-line errors instead of tracebacks, locks, no orphans)."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_runner import YCBV, fake_config, keyframe_list, quiet_run
from test_runner_reliability import FAKE, _alive, _bench, _descendants, _env, _start, _wait_for

from bench.errors import InputError
from bench.runner import merge
from bench.runner.merge import same_results
from bench.runner.shards import read_header, shard_path

TESTS = Path(__file__).resolve().parent


def _one_line(res: subprocess.CompletedProcess, status: int = 2) -> str:
    assert res.returncode == status, res.stderr
    assert "Traceback" not in res.stderr, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    return lines[0]


def _live_lock(folder: Path, name: str = "run.lock") -> subprocess.Popen:
    """A lock file in ``folder`` owned by a live process (a sleeping child); kill it when done."""
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname()}) + "\n")
    return holder


# ---- 1. shards of another plan are never merged -----------------------------------------------------------


@pytest.mark.shared
def test_a_shard_of_another_plan_is_refused_on_resume(tmp_path):
    """A run of plan 2,1,1 (one worker), its config.json and later shards deleted, resumed with two workers (plan
    1,1,1,1): the old first shard holds frames 0 and 1, the new plan's second shard frame 1 again."""
    keys = keyframe_list(tmp_path, 4)
    cfg = fake_config(keys, shard_size=None)
    out = tmp_path / "run"
    first = quiet_run(cfg, out, workers=1)
    assert first.shards_total == 3 and read_header(shard_path(out, 0))["stop"] == 2
    (out / "config.json").unlink()
    for i in (1, 2):
        shard_path(out, i).unlink()
    with pytest.raises(InputError, match="shard of another plan") as err:
        quiet_run(cfg, out, workers=2)
    assert err.value.path == str(shard_path(out, 0))


@pytest.mark.shared
def test_a_copied_shard_is_refused_by_merge(tmp_path):
    cfg = fake_config(keyframe_list(tmp_path, 3), shard_size=1)
    out = quiet_run(cfg, tmp_path / "run").run_dir
    shutil.copy(shard_path(out, 1), shard_path(out, 2))
    res = _bench(["merge", str(out)])
    line = _one_line(res)
    assert f"{shard_path(out, 2)}: field 'start': shard of another plan" in line
    with pytest.raises(InputError, match="shard of another plan"):
        merge(out, quiet=True)


@pytest.mark.shared
def test_a_frame_in_two_shards_is_refused(tmp_path, monkeypatch):
    """Even with headers that claim the planned frames, a frame counted twice is an error."""
    from bench.runner import shards as shards_mod
    from bench.runner.shards import read_rows, write_shard

    cfg = fake_config(keyframe_list(tmp_path, 2), shard_size=1)
    out = quiet_run(cfg, tmp_path / "run").run_dir
    header = read_header(shard_path(out, 1))
    rows0 = read_rows(shard_path(out, 0))
    write_shard(shard_path(out, 1), rows0, {k: v for k, v in header.items() if k != shards_mod.CHECKSUM_FIELD})
    with pytest.raises(InputError, match="is also in shard 0000"):
        merge(out, quiet=True)


# ---- 2. report reads only this run's merge -----------------------------------------------------------------


@pytest.mark.shared
def test_report_refuses_another_runs_instances(tmp_path, capsys):
    from bench.cli import main

    keys = keyframe_list(tmp_path, 2)
    a = quiet_run(fake_config(keys, seed=0), tmp_path / "a").run_dir
    b = quiet_run(fake_config(keys, seed=1), tmp_path / "b").run_dir
    shutil.copy(b / "instances.parquet", a / "instances.parquet")
    assert main(["report", str(a), "--out", str(tmp_path / "rep"), "--figure-frames", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{a / 'instances.parquet'}: field 'config_hash': not this run's merge" in err
    assert len(err.splitlines()) == 1
    shutil.copy(shard_path(a, 0), a / "instances.parquet")  # a shard is not the merge
    assert main(["report", str(a), "--out", str(tmp_path / "rep"), "--figure-frames", "0"]) == 2
    assert "field 'plan': not the merge of this run's planned shards" in capsys.readouterr().err
    assert not (tmp_path / "rep" / "table1.csv").exists()


# ---- 3. bench cache removes only its own entries -----------------------------------------------------------


def test_cache_never_follows_a_symlink_out_of_its_folder_nor_removes_other_files(tmp_path):
    from bench import cache

    root, elsewhere = tmp_path / "cache", tmp_path / "user"
    elsewhere.mkdir()
    mine = hashlib.sha256(b"x").hexdigest() + ".npz"
    for name in ("data.npz", mine):
        (elsewhere / name).write_bytes(b"user data")
        os.utime(elsewhere / name, (1, 1))
    root.mkdir()
    (root / "gt").symlink_to(elsewhere, target_is_directory=True)
    (root / "trees").mkdir()
    for name in ("notes.npz", mine):
        (root / "trees" / name).write_bytes(b"t")
        os.utime(root / "trees" / name, (1, 1))
    assert [e.path for e in cache.entries(root)] == [root / "trees" / mine]
    res = subprocess.run(
        [sys.executable, "-m", "bench.cli", "cache", "--older-than", "1"],
        capture_output=True,
        text=True,
        env={**os.environ, "ARC6D_CACHE": str(root)},
    )
    assert res.returncode == 0, res.stderr
    assert "removed 1 entries" in res.stdout
    assert (elsewhere / "data.npz").is_file() and (elsewhere / mine).is_file()
    assert (root / "trees" / "notes.npz").is_file() and not (root / "trees" / mine).exists()


# ---- 4. report never overwrites one run's files with another's -----------------------------------------------


@pytest.mark.shared
def test_report_of_runs_sharing_a_label_writes_one_file_each(tmp_path):
    from bench.report import report

    keys = keyframe_list(tmp_path, 2)
    runs = [quiet_run(fake_config(keys, seed=s), tmp_path / f"r{s}").run_dir for s in range(3)]
    paths = report(runs, tmp_path / "rep", figure_frames=0)
    bops = sorted((tmp_path / "rep" / "bop").glob("*.csv"))
    assert len(bops) == 3, bops
    assert len({p.read_bytes() for p in bops}) == 3  # three runs' poses, none overwritten
    assert sorted(p for k, p in paths.items() if k.startswith("bop:")) == bops


# ---- 5. a damaged cache entry is rebuilt, never a traceback --------------------------------------------------


def _damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "flipped":
        b = bytearray(data)
        for at in range(len(b) // 3, len(b) // 3 + 8):
            b[at] ^= 0xFF
        path.write_bytes(bytes(b))
    else:
        path.write_bytes(b"")


DAMAGES = ["truncated", "flipped", "empty"]


@pytest.mark.shared
@pytest.mark.parametrize("how", DAMAGES)
def test_damaged_gt_and_digest_entries_are_rebuilt(tmp_path, monkeypatch, capsys, how):
    from bench.datasets import YCBVideo
    from bench.datasets.gt_cache import cache_path, cached_frames

    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path / "cache"))
    ds = YCBVideo(YCBV, keyframe_list(tmp_path, 3))
    first = cached_frames(ds)
    entries = sorted((tmp_path / "cache" / "gt").glob("*.npz")) + sorted((tmp_path / "cache" / "digests").glob("*.npz"))
    assert len(entries) >= 2
    for e in entries:
        _damage(e, how)
    capsys.readouterr()
    again = cached_frames(ds)
    err = capsys.readouterr().err
    assert [f.key for f in again] == [f.key for f in first]
    for fa, fb in zip(first, again):
        assert [o.T_cam_obj.tobytes() for o in fa.objects] == [o.T_cam_obj.tobytes() for o in fb.objects]
    noted = err.count("rebuilding the unreadable cache entry")
    assert noted == len(entries) if how != "flipped" else noted >= 1, err  # a flip may hit unused bytes
    assert cache_path(ds).is_file()
    cached_frames(ds)
    assert "rebuilding" not in capsys.readouterr().err  # the rebuilt entries read back


@pytest.mark.shared
@pytest.mark.parametrize("how", DAMAGES)
def test_damaged_init_tree_and_mesh_entries_are_rebuilt(tmp_path, monkeypatch, capsys, how):
    import scipy.io

    from bench import mesh_cache, scoring
    from bench.inits.per_keyframe import SimpleMatResults
    from bench.inits.result_cache import cached_reads

    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path / "cache"))
    res = tmp_path / "res"
    res.mkdir()
    scipy.io.savemat(
        str(res / "0000.mat"), {"class_ids": np.array([[1, 2]]), "poses": np.array([[1.0, 0, 0, 0, 0.1, 0.2, 0.5]] * 2)}
    )
    src = SimpleMatResults("simple", res, num_classes=5)
    paths = [res / "0000.mat"]
    reads = cached_reads(src, paths)
    pts = np.random.default_rng(0).normal(size=(3000, 3)) * 0.05
    tree = scoring._cached_tree(pts)
    obj = YCBV / "models" / "002_master_chef_can" / "textured.obj"
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    mesh = mesh_cache.load_refinement_mesh(obj)
    entries = [next((tmp_path / "cache" / kind).glob("*.npz")) for kind in ("inits", "trees", "meshes")]
    for e in entries:
        _damage(e, how)
    capsys.readouterr()
    again = cached_reads(src, paths)
    assert again[paths[0]][0].tolist() == reads[paths[0]][0].tolist()
    assert [T.tobytes() for T in again[paths[0]][1]] == [T.tobytes() for T in reads[paths[0]][1]]
    tree2 = scoring._cached_tree(pts)
    q = np.random.default_rng(1).normal(size=(50, 3)) * 0.05
    assert np.array_equal(tree2.query(q)[0], tree.query(q)[0]) if hasattr(tree, "query") else True
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    mesh2 = mesh_cache.load_refinement_mesh(obj)
    assert mesh2.vertices.tobytes() == mesh.vertices.tobytes() and mesh2.faces.tobytes() == mesh.faces.tobytes()
    err = capsys.readouterr().err
    for e in entries:
        assert f"rebuilding the unreadable cache entry {e}" in err, err
        assert e.is_file()


@pytest.mark.shared
def test_run_with_an_empty_mesh_entry_refines_every_frame(tmp_path, monkeypatch):
    """The silhouettes of the fake pipeline need no mesh; the real one reads every model through the cache: an
    empty entry there used to fail each frame. Here: the mesh loader itself after an empty entry."""
    from bench import mesh_cache

    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path / "cache"))
    obj = YCBV / "models" / "002_master_chef_can" / "textured.obj"
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    mesh_cache.load_refinement_mesh(obj)
    (entry,) = (tmp_path / "cache" / "meshes").glob("*.npz")
    entry.write_bytes(b"")
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    assert len(mesh_cache.load_refinement_mesh(obj).faces) > 0
    assert entry.stat().st_size > 0


# ---- 6. training: checksummed checkpoints, lock, no orphans ------------------------------------------------


def _tiny_state():
    import torch

    from refiner.abstraction.training import CHECKPOINT_FORMAT

    return {
        "format": CHECKPOINT_FORMAT,
        "net_config": {"width": 8},
        "model": {"w": torch.arange(64.0)},
        "optimizer": {
            "state": {0: {"exp_avg": torch.ones(32), "step": torch.tensor(3.0)}},
            "param_groups": [{"lr": 0.01, "params": [0]}],
        },
        "step": 3,
        "history": [{"total": 0.5}],
    }


def test_a_checkpoint_with_flipped_bytes_is_refused(tmp_path):
    import torch

    from refiner.abstraction.training import CHECKSUM_KEY, _save_atomic, payload_sha256, verify_checksum, with_checksum

    state = with_checksum(_tiny_state())
    path = _save_atomic(state, tmp_path / "last.pt")
    loaded = torch.load(path, weights_only=True)
    verify_checksum(loaded, path)  # intact: accepted
    assert loaded[CHECKSUM_KEY] == payload_sha256(_tiny_state())
    data = bytearray(path.read_bytes())
    at = data.find(np.ones(32, np.float32).tobytes())  # the Adam moment, stored verbatim
    assert at > 0
    for i in range(8):
        data[at + 4 * i + 3] ^= 0x01
    path.write_bytes(bytes(data))
    damaged = torch.load(path, weights_only=True)  # torch itself does not notice
    with pytest.raises(ValueError, match="damaged checkpoint"):
        verify_checksum(damaged, path)
    old = _tiny_state()  # shipped checkpoints carry none: accepted
    verify_checksum(old, path)


def test_the_shipped_checkpoints_still_load(repo_dir):
    from bench.checkpoint import load_checkpoint_network
    from bench.paths import NETWORKS_DIR

    shipped = sorted(NETWORKS_DIR.glob("*_net.pt")) + sorted((repo_dir / "results").glob("descriptors*/*_net.pt"))
    assert {p.name for p in shipped[:2]} == {"descriptor_net.pt", "segmentation_net.pt"}
    for path in shipped:
        assert load_checkpoint_network(path) is not None


@pytest.mark.slow
@pytest.mark.parametrize("content", ["truncated", "garbage"])
def test_train_resume_from_a_damaged_last_pt_is_one_line(tmp_path, content):
    out = tmp_path / "train"
    out.mkdir()
    if content == "truncated":
        path = out / "last.pt"
        from refiner.abstraction.training import _save_atomic, with_checksum

        _save_atomic(with_checksum(_tiny_state()), path)
        path.write_bytes(path.read_bytes()[:300])
    else:
        (out / "last.pt").write_bytes(np.random.default_rng(0).bytes(2000))
    res = _bench(
        [
            "train-descriptors",
            "--objective",
            "coords",
            "--descriptor-dim",
            "3",
            "--out",
            str(out),
            "--resume",
            "--steps",
            "2",
            "--no-progress",
        ]
    )
    line = _one_line(res)
    assert f"{out / 'last.pt'}: field '--resume'" in line
    assert not (out / "run.lock").exists()


def test_two_trainings_into_one_out_are_refused(tmp_path):
    out = tmp_path / "train"
    holder = _live_lock(out)
    try:
        res = _bench(
            [
                "train-descriptors",
                "--objective",
                "coords",
                "--descriptor-dim",
                "3",
                "--out",
                str(out),
                "--steps",
                "2",
                "--no-progress",
            ]
        )
        line = _one_line(res)
        assert f"run directory in use by PID {holder.pid}" in line
    finally:
        holder.kill()
        holder.wait()


STREAM_SCRIPT = """
import os, sys, time
sys.path.insert(0, {tests!r})
from bench.coord_data import Prefetcher
from runner_fakes import counting_source
if __name__ == "__main__":
    p = Prefetcher(counting_source, 0, depth=2)
    p(0)
    print(p._proc.pid, flush=True)
    time.sleep(60)
"""


@pytest.mark.slow
def test_a_killed_trainer_leaves_no_stream_worker(tmp_path):
    script = tmp_path / "trainer.py"
    script.write_text(STREAM_SCRIPT.format(tests=str(TESTS)))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=_env())
    try:
        worker = int(proc.stdout.readline())
        family = _descendants(proc.pid)
        assert worker in family
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 20
    while any(_alive(p) for p in family) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [p for p in family if _alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, "the stream worker (or the resource tracker) outlived the killed trainer"


# ---- 7. merge takes the run's lock ------------------------------------------------------------------------


@pytest.mark.shared
def test_merge_refuses_a_run_directory_in_use(tmp_path):
    out = quiet_run(fake_config(keyframe_list(tmp_path, 2)), tmp_path / "run").run_dir
    holder = _live_lock(out)
    try:
        line = _one_line(_bench(["merge", str(out)]))
        assert f"run directory in use by PID {holder.pid}" in line and "field 'RUN_DIR'" in line
    finally:
        holder.kill()
        holder.wait()
    res = _bench(["merge", str(out)])  # the holder is gone: a stale lock
    assert res.returncode == 0 and "bench merge: removed a stale lock" in res.stderr
    assert not (out / "run.lock").exists()


# ---- 8. damaged headers are one-line errors ---------------------------------------------------------------


def _footer_positions(path: Path, n: int) -> list[int]:
    size = path.stat().st_size
    footer = int.from_bytes(path.read_bytes()[-8:-4], "little")
    start = size - 8 - footer
    return sorted({start + (k * (footer - 1)) // (n - 1) for k in range(n)})


@pytest.mark.shared
@pytest.mark.slow
def test_bit_flips_in_shard_and_instances_headers_are_errors_or_harmless(tmp_path):
    from bench.runner.merge import read_merged_instances, read_run_info

    cfg = fake_config(keyframe_list(tmp_path, 2), shard_size=2)
    res = quiet_run(cfg, tmp_path / "run")
    out, info = res.run_dir, read_run_info(res.run_dir)
    for path in (shard_path(out, 0), out / "instances.parquet"):
        good = path.read_bytes()
        for at in _footer_positions(path, 60):
            for mask in (0x01, 0x20, 0x80):
                data = bytearray(good)
                data[at] ^= mask
                path.write_bytes(bytes(data))
                try:
                    if path.name == "instances.parquet":
                        rows = read_merged_instances(out, info)
                    else:
                        from bench.runner.merge import load_instances

                        rows = load_instances(out, info)
                except InputError:
                    continue
                assert same_results(rows.reset_index(drop=True), res.merged.instances), (path.name, at, mask)
        path.write_bytes(good)


# ---- 9. basin: SIGTERM like bench run ------------------------------------------------------------------------


@pytest.mark.shared
@pytest.mark.slow
def test_basin_sigterm_is_one_line_and_releases_the_locks(tmp_path):
    keys = keyframe_list(tmp_path, 6)
    out = tmp_path / "basin"
    args = [
        "basin",
        "--axis",
        "rot",
        *FAKE[2:],
        "--keyframes",
        str(keys),
        "--shard-size",
        "1",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    proc = _start(args, sleep_s=0.5, stderr_path=tmp_path / "stderr.txt")
    _wait_for(lambda: shard_path(out / "run_rot", 0).exists(), proc, "a first shard")
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(timeout=60)
    err = (tmp_path / "stderr.txt").read_text()
    assert rc == 143, err
    assert "Traceback" not in err and "leaked semaphore" not in err, err
    assert err.strip().splitlines()[-1].startswith("bench basin: terminated (SIGTERM)")
    assert not (out / "run.lock").exists() and not (out / "run_rot" / "run.lock").exists()


# ---- 10. a resumed run retries failed frames ---------------------------------------------------------------


@pytest.mark.shared
def test_resume_retries_the_frames_that_failed(tmp_path, monkeypatch, capsys):
    keys = keyframe_list(tmp_path, 4)
    bad = keys.read_text().split()[2]
    cfg = fake_config(keys, shard_size=2)
    monkeypatch.setenv("ARC6D_FAKE_FAIL_KEY", bad)
    first = quiet_run(cfg, tmp_path / "run")
    assert first.frames_failed == 1
    monkeypatch.delenv("ARC6D_FAKE_FAIL_KEY")  # the cause is fixed
    capsys.readouterr()
    kept = quiet_run(cfg, tmp_path / "run", keep_failed=True)
    assert kept.frames_failed == 1 and kept.shards_run == 0 and "retrying" not in capsys.readouterr().err
    again = quiet_run(cfg, tmp_path / "run")
    assert "retrying 1 failed frame(s) of 1 finished shard(s) (--keep-failed keeps them)" in capsys.readouterr().err
    assert again.frames_failed == 0 and again.shards_run == 1 and again.shards_skipped == 1
    fresh = quiet_run(cfg, tmp_path / "fresh")
    assert same_results(again.merged.instances, fresh.merged.instances)


# ---- 11. sizes are checked before allocation ---------------------------------------------------------------


def test_a_huge_poses_array_in_a_meta_file_is_refused_from_its_header(tmp_path, monkeypatch):
    import scipy.io

    from bench.datasets.matfile import MAX_MAT_ELEMENTS, load_mat

    path = tmp_path / "000001-meta.mat"
    n = MAX_MAT_ELEMENTS // 12 + 1
    scipy.io.savemat(str(path), {"cls_indexes": np.ones((1, 1)), "poses": np.zeros((3, 4, n))}, do_compression=True)
    assert path.stat().st_size < MAX_MAT_ELEMENTS  # a small file...

    def no_load(*a, **k):
        raise AssertionError("loadmat called: the array would have been allocated")

    monkeypatch.setattr(scipy.io, "loadmat", no_load)
    with pytest.raises(InputError, match=r"shape \(3, 4, \d+\) .* is larger than any valid file's") as err:
        load_mat(path, variables=["cls_indexes", "poses"])
    assert err.value.field == "poses" and err.value.path == str(path)


def test_a_text_input_larger_than_the_limit_is_refused_before_reading(tmp_path, monkeypatch):
    from bench.datasets.textfile import read_text

    path = tmp_path / "big.csv"
    path.write_text("scene_id,im_id\n" + "1,1\n" * 100)
    monkeypatch.setattr(Path, "read_bytes", lambda self: (_ for _ in ()).throw(AssertionError("read")))
    with pytest.raises(InputError, match="larger than the 64 bytes"):
        read_text(path, "BOP results CSV", max_bytes=64)


# ---- 12. one line where a traceback was --------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, expected",
    [
        (["train-descriptors", "--resolution", "64", "--out", "x"], "field '--resolution': expected WIDTHxHEIGHT"),
        (["train-descriptors", "--resolution", "16x16", "--out", "x"], "field '--resolution': resolution must be"),
        (["synth", "--seed", "-5", "--out", "x"], "field '--seed': must be an integer >= 0, got -5"),
    ],
)
def test_bad_values_are_one_line(tmp_path, args, expected):
    line = _one_line(_bench(args, cwd=tmp_path))
    assert expected in line


@pytest.mark.shared
def test_a_lock_that_is_a_folder_is_one_line(tmp_path):
    keys = keyframe_list(tmp_path, 2)
    out = tmp_path / "run"
    (out / "run.lock").mkdir(parents=True)
    line = _one_line(_bench(["run", *FAKE, "--keyframes", str(keys), "--workers", "1", "--out", str(out)]))
    assert f"{out / 'run.lock'}: field '--out': is not a lock file" in line


@pytest.mark.shared
def test_a_full_disk_while_writing_a_shard_is_one_line(tmp_path, monkeypatch, capsys):
    import pyarrow.parquet as pq

    from bench.cli import main

    keys = keyframe_list(tmp_path, 2)
    out = tmp_path / "run"

    def full(table, where, *a, **k):
        Path(where).write_bytes(b"half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(where))

    monkeypatch.setattr(pq, "write_table", full)
    monkeypatch.syspath_prepend(str(TESTS))
    assert main(["run", *FAKE, "--keyframes", str(keys), "--workers", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "No space left on device" in err and len(err.splitlines()) == 1, err
    assert not list((out / "shards").glob(".*.tmp"))  # no half file left
    assert not (out / "run.lock").exists()


def test_synth_into_an_unwritable_out_is_one_line(tmp_path, ycbv_models):
    line = _one_line(_bench(["synth", "--out", "/proc/arc6d-synth-out", "--scenes", "1", "--frames-per-scene", "1"]))
    assert "/proc/arc6d-synth-out: field '--out': cannot create or write the output folder" in line


def test_an_unwritable_cache_or_a_full_disk_while_synth_mini_is_generated_is_one_line(
    tmp_path, monkeypatch, ycbv_models
):
    import bench.synth as synth

    with pytest.raises(InputError, match="cannot write the cache folder") as err:
        synth.ensure_default_dataset("/proc/arc6d-cache")  # cannot be created, even by root
    assert err.value.field == "ARC6D_CACHE"

    def full(root, **kw):
        Path(root).mkdir(parents=True, exist_ok=True)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(synth, "generate", full)
    with pytest.raises(InputError, match="No space left on device") as err:
        synth.ensure_default_dataset(tmp_path / "cache")
    assert err.value.field == "ARC6D_CACHE"
    assert not synth._is_current(tmp_path / "cache" / synth.DEFAULT_DATASET_NAME)  # generated again next time


@pytest.mark.slow
def test_a_bad_segmentation_checkpoint_is_refused_before_any_work(tmp_path):
    bad = tmp_path / "seg.pt"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    out = tmp_path / "run"
    res = _bench(
        [
            "run",
            "--init",
            "perturbed:10,0.01",
            "--limit",
            "1",
            "--no-progress",
            "--segmentation-checkpoint",
            str(bad),
            "--out",
            str(out),
        ]
    )
    line = _one_line(res)
    assert f"{bad}: field '--segmentation-checkpoint': not a loadable" in line
    assert not (out / "shards").exists()
