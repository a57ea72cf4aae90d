"""Trustworthy runs (issue 13): a failed run never looks finished, no orphan workers, no unlocked overlap, the
same numbers whatever the worker count, damaged shards and leftovers detected, one-line errors."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from test_runner import YCBV, fake_config, keyframe_list, quiet_run, root_with_extra_keys

from bench.errors import InputError
from bench.runner.merge import same_results
from bench.runner.shards import read_header, shard_path

pytestmark = pytest.mark.shared  # the real YCB-Video material (skipped where it is absent)

TESTS = Path(__file__).resolve().parent
FAKE = [
    "--init",
    "fake",
    "--data-root",
    str(YCBV),
    "--abstraction",
    "none",
    "--iterations",
    "3",
    "--no-progress",
    "--pipeline",
    "runner_fakes:build",
]


def _env(sleep_s: float = 0.0) -> dict:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]),
        "ARC6D_FAKE_SLEEP_S": str(sleep_s),
    }


def _bench(args: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "bench.cli", *args], env=_env(), capture_output=True, text=True, timeout=120, **kw
    )


def _start(args: list[str], sleep_s: float, stderr_path: Path) -> subprocess.Popen:
    """Start ``bench ARGS`` with stderr to a file (a pipe would block reading while orphans hold it open)."""
    with open(stderr_path, "w") as err:
        return subprocess.Popen(
            [sys.executable, "-m", "bench.cli", *args], env=_env(sleep_s), stdout=subprocess.DEVNULL, stderr=err
        )


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    return kids


def _descendants(pid: int) -> set[int]:
    kids, out, todo = _children(), set(), [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) != "Z"
    except OSError:
        return False


def _wait_for(predicate, proc: subprocess.Popen, what: str, timeout: float = 60):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert proc.poll() is None, f"exited early with status {proc.returncode}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


# ---- 1. a failed run must not look finished -----------------------------------------------------------------


@pytest.mark.slow
def test_no_frame_succeeded_exits_1_without_tables(tmp_path):
    root = root_with_extra_keys(tmp_path, ["0099/000001", "0099/000002"])
    keys = tmp_path / "bad_keys.txt"
    keys.write_text("0099/000001\n0099/000002\n")
    out = tmp_path / "run"
    res = _bench(
        [
            "run",
            *FAKE[:2],
            "--data-root",
            str(root),
            *FAKE[4:],
            "--keyframes",
            str(keys),
            "--workers",
            "1",
            "--out",
            str(out),
        ]
    )
    assert res.returncode == 1, res.stderr
    assert "no frame succeeded (2 of 2 failed" in res.stderr and "Traceback" not in res.stderr
    assert not (out / "instances.parquet").exists() and not (out / "refined" / "table.csv").exists()
    outcome = json.loads((out / "config.json").read_text())["outcome"]
    assert (outcome["frames"], outcome["frames_failed"], outcome["frames_ok"]) == (2, 2, 0)


@pytest.mark.slow
def test_checks_before_any_work(tmp_path):
    bad = tmp_path / "random.pt"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    common = ["run", "--init", "perturbed:10,0.01", "--limit", "1", "--no-progress"]
    res = _bench([*common, "--checkpoint", str(bad), "--out", str(tmp_path / "a")])
    assert res.returncode == 2 and f"{bad}: field '--checkpoint': not a loadable" in res.stderr
    assert "weights_only=False" not in res.stderr and "`weights_only` set to `False`" not in res.stderr
    res = _bench([*common, "--device", f"cuda:{torch.cuda.device_count()}", "--out", str(tmp_path / "b")])
    assert res.returncode == 2 and "field '--device'" in res.stderr
    res = _bench(["run", "--init", "perturbed:10,inf", "--limit", "1", "--no-progress", "--out", str(tmp_path / "c")])
    assert res.returncode == 2 and "finite TRANS_M" in res.stderr
    for name in "abc":
        assert not (tmp_path / name / "shards").exists()


def test_refinement_error_stays_first_when_scoring_fails_too(tmp_path):
    from bench.runner import RunFailed

    cfg = fake_config(keyframe_list(tmp_path, 2), extra={"broken": True}, overlap=True)  # scoring renders
    with pytest.raises(RunFailed, match="no frame succeeded"):
        quiet_run(cfg, tmp_path / "run")
    from bench.runner.shards import read_rows

    rows = read_rows(shard_path(tmp_path / "run", 0))
    assert rows["error"].str.startswith("RuntimeError: network exploded").all()  # the cause, first
    assert rows["error"].str.contains("network exploded; scoring: FileNotFoundError").any()


# ---- 2. no orphan workers, SIGTERM, lock ------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killed_parent_leaves_no_workers(tmp_path, sig):
    keys = keyframe_list(tmp_path, 8)
    out = tmp_path / "run"
    proc = _start(
        ["run", *FAKE, "--keyframes", str(keys), "--shard-size", "1", "--workers", "2", "--out", str(out)],
        sleep_s=0.5,
        stderr_path=tmp_path / "stderr.txt",
    )
    _wait_for(lambda: shard_path(out, 0).exists() or shard_path(out, 1).exists(), proc, "a first shard")
    family = _descendants(proc.pid)
    assert len(family) >= 2, family  # at least the two workers
    proc.send_signal(sig)
    rc = proc.wait(timeout=60)
    deadline = time.monotonic() + 20
    while any(_alive(p) for p in family) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [p for p in family if _alive(p)]
    for p in left:  # do not leave them running after the test
        os.kill(p, signal.SIGKILL)
    assert not left, "processes outlived the killed parent"
    err = (tmp_path / "stderr.txt").read_text()
    shards = sorted(p.name for p in (out / "shards").glob("*.parquet"))
    time.sleep(1.5)
    assert sorted(p.name for p in (out / "shards").glob("*.parquet")) == shards  # nobody writes on
    assert not (out / "instances.parquet").exists()
    if sig == signal.SIGTERM:
        assert rc == 143, err
        assert err.strip().splitlines()[-1].startswith("bench run: terminated (SIGTERM)") and "Traceback" not in err
        assert not (out / "run.lock").exists()
        resumed = quiet_run(fake_config(keys, shard_size=1), out, workers=1)
        assert resumed.shards_skipped == len(shards) and resumed.merged is not None
    else:
        assert rc == -signal.SIGKILL


@pytest.mark.slow
def test_second_run_into_the_same_out_is_refused_and_a_stale_lock_is_taken_over(tmp_path):
    keys = keyframe_list(tmp_path, 4)
    out = tmp_path / "run"
    args = ["run", *FAKE, "--keyframes", str(keys), "--shard-size", "1", "--workers", "1", "--out", str(out)]
    first = _start(args, sleep_s=0.3, stderr_path=tmp_path / "stderr.txt")
    try:
        _wait_for(lambda: (out / "run.lock").exists(), first, "the lock")
        second = _bench(args)
        assert second.returncode == 2
        assert f"run directory in use by PID {first.pid}" in second.stderr and "run.lock" in second.stderr
    finally:
        first.kill()
        first.wait()
    assert json.loads((out / "run.lock").read_text())["pid"] == first.pid  # SIGKILL: the lock stays, stale
    res = _bench(args)
    assert res.returncode == 0, res.stderr
    assert f"removed a stale lock {out / 'run.lock'} (PID {first.pid} is gone)" in res.stderr
    assert not (out / "run.lock").exists() and (out / "instances.parquet").exists()


# ---- 3. the same numbers whatever the worker count ---------------------------------------------------------


def test_same_numbers_with_one_or_two_workers_at_default_threads(tmp_path):
    """Runs with torch's default thread count (all cores, at least 2 here), not pinned to one."""
    before = torch.get_num_threads()
    torch.set_num_threads(max(2, os.cpu_count() or 1))
    try:
        threads = torch.get_num_threads()
        cfg = fake_config(keyframe_list(tmp_path, 4), shard_size=1, extra={"thread_sensitive": True})
        one = quiet_run(cfg, tmp_path / "one", workers=1)
        assert torch.get_num_threads() == threads  # the caller's setting is restored
        two = quiet_run(cfg, tmp_path / "two", workers=2)
    finally:
        torch.set_num_threads(before)
    assert one.merged.info["config_hash"] == two.merged.info["config_hash"]
    assert same_results(one.merged.instances, two.merged.instances)


# ---- 5. one-line errors -----------------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["file", "unwritable"])
def test_bad_out_is_one_line_before_any_work(tmp_path, case):
    keys = keyframe_list(tmp_path, 2)
    if case == "file":
        out = tmp_path / "taken"
        out.write_text("x")
        message = f"{out}: field '--out': exists and is not a directory"
    else:
        out = Path("/sys/arc6d-test-unwritable")  # not creatable, even by root
        message = f"{out}: field '--out': cannot create or write the output folder"
    res = _bench(["run", *FAKE, "--keyframes", str(keys), "--workers", "1", "--out", str(out)])
    assert res.returncode == 2 and message in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr
    res = _bench(["eval", "--data-root", str(YCBV), "--keyframes", str(keys), "--init", "gt", "--out", str(out)])
    assert res.returncode == 2 and message in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_config_json_not_an_object(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text("[1, 2]\n")
    res = _bench(["merge", str(run_dir)])
    assert res.returncode == 2 and "config.json: expected a JSON object, got list" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("content", [b"", b"not a checkpoint at all\n"])
def test_fuse_bad_checkpoint_is_one_line(tmp_path, content):
    ckpt = tmp_path / "net.pt"
    ckpt.write_bytes(content)
    res = _bench(["fuse", "--checkpoint", str(ckpt), "--data-root", str(YCBV), "--out", str(tmp_path / "f")])
    assert res.returncode == 2 and f"{ckpt}: field '--checkpoint'" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "weights_only" not in res.stderr


# ---- 6. leftovers and integrity --------------------------------------------------------------------------


def test_damaged_shard_bytes_are_detected_on_merge(tmp_path):
    from bench.runner import merge

    cfg = fake_config(keyframe_list(tmp_path, 2), shard_size=2)
    res = quiet_run(cfg, tmp_path / "run")
    path = shard_path(res.run_dir, 0)
    value = np.float64(res.merged.instances["T_init"].iloc[0][3])  # a translation of the first pose
    data = bytearray(path.read_bytes())
    at = data.find(value.tobytes())
    assert at > 0, "the value is not stored verbatim in the shard"
    data[at + 7] ^= 0x7F  # its exponent: a huge number
    path.write_bytes(bytes(data))
    assert read_header(path)["config_hash"] == res.merged.info["config_hash"]  # the footer is intact
    with pytest.raises(InputError, match="do not match the checksum") as err:
        merge(res.run_dir, quiet=True)
    assert err.value.path == str(path) and err.value.field == "rows_sha256"


def test_resume_removes_temp_files_of_a_killed_run(tmp_path):
    cfg = fake_config(keyframe_list(tmp_path, 4), shard_size=2)
    run_dir = quiet_run(cfg, tmp_path / "run").run_dir
    leftover = run_dir / "shards" / ".0001.parquet.999999.tmp"
    leftover.write_bytes(b"half a shard")
    quiet_run(cfg, run_dir)
    assert not leftover.exists()


def test_config_json_is_world_readable_like_the_shards(tmp_path):
    run_dir = quiet_run(fake_config(keyframe_list(tmp_path, 2)), tmp_path / "run").run_dir
    old = os.umask(0o022)
    os.umask(old)
    expected = 0o666 & ~old
    for path in (run_dir / "config.json", shard_path(run_dir, 0), run_dir / "refined" / "table.csv"):
        assert stat.S_IMODE(path.stat().st_mode) == expected, path


def test_zero_workers_is_an_error(tmp_path):
    with pytest.raises(InputError, match="must be >= 1") as err:
        quiet_run(fake_config(keyframe_list(tmp_path, 2)), tmp_path / "run", workers=0)
    assert err.value.field == "--workers"
