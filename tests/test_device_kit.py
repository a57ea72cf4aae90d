"""scripts/device_kit.py's pure logic: wheel checks, the size budget, the device command, the manifest, the
synthetic set's models root. Nothing is downloaded."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("device_kit", REPO / "scripts" / "device_kit.py")
dk = importlib.util.module_from_spec(_spec)
sys.modules["device_kit"] = dk
_spec.loader.exec_module(dk)
MIB = dk.MIB


def fake_wheel(folder: Path, filename: str, requires: list[str] = ()) -> Path:
    path = folder / filename
    name, version = filename.split("-")[:2]
    meta = "Metadata-Version: 2.1\nName: {}\nVersion: {}\n{}".format(
        name, version, "".join(f"Requires-Dist: {r}\n" for r in requires)
    )
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(f"{name}-{version}.dist-info/METADATA", meta)
    return path


def test_size_report_refuses_a_kit_over_the_budget():
    ok = dk.size_report(22 * MIB, {".devkit": 30 * MIB})
    assert ok["total_bytes"] == 52 * MIB and ok["margin_bytes"] == 12 * MIB
    with pytest.raises(dk.KitError, match="over the kit's budget"):
        dk.size_report(22 * MIB, {".devkit": 37 * MIB})  # 59 MiB: under 64, over the 58-MiB budget
    with pytest.raises(dk.KitError):
        dk.size_report(1, {"a": 10}, limit=8, budget=100)  # over the device limit itself


def test_device_command_fits_and_names_every_carried_path():
    cmd = dk.device_command([dk.KIT])
    assert cmd == "bash scripts/device_check.sh .devkit" and len(cmd) <= dk.MAX_COMMAND_CHARS
    carry = [".devkit", ".gl", "data dir"]
    cmd = dk.device_command(carry)
    assert "'data dir'" in cmd and all(c in cmd for c in carry)
    for bad in ([], [f"p{i}" for i in range(9)], ["/abs"], ["../up"], ["x" * 201]):
        with pytest.raises(dk.KitError):
            dk.device_command(bad)
    assert len(dk.device_command([("d" * 199) + str(i) for i in range(8)])) < dk.MAX_COMMAND_CHARS
    with pytest.raises(dk.KitError, match="characters"):
        dk.device_command(["'" * 200, "'" * 199])  # each quote quoted: over 2000 characters


def test_wheel_tags_and_requirements():
    assert dk.wheel_fits_device("moderngl-5.13.0-cp312-cp312-manylinux2014_x86_64.manylinux_2_17_x86_64.whl")
    assert dk.wheel_fits_device("pyrender-0.1.45-py3-none-any.whl")
    assert not dk.wheel_fits_device("moderngl-5.13.0-cp311-cp311-manylinux_2_17_x86_64.whl")
    assert not dk.wheel_fits_device("moderngl-5.13.0-cp312-cp312-win_amd64.whl")
    assert not dk.wheel_fits_device("x-1-cp312-cp312-manylinux_2_17_aarch64.whl")
    meta = (
        "Requires-Dist: numpy>=1.21\nRequires-Dist: Pillow\nRequires-Dist: pyglet (>=1.4.10)\n"
        "Requires-Dist: sphinx ; extra == 'docs'\nRequires-Dist: importlib_metadata; python_version < \"3.8\"\n"
    )
    assert dk.requirements(meta) == ["numpy", "pillow", "pyglet"]


def test_check_wheels_finds_gaps_duplicates_and_shadowing(tmp_path):
    a = fake_wheel(tmp_path, "pyrender-0.1.45-py3-none-any.whl", ["numpy", "pyglet (>=1.4)", "doc; extra == 'x'"])
    assert dk.check_wheels([a]) == [
        "pyrender-0.1.45-py3-none-any.whl requires pyglet: neither in the kit nor on the device"
    ]
    b = fake_wheel(tmp_path, "pyglet-2.1.19-py3-none-any.whl")
    assert dk.check_wheels([a, b]) == []
    c = fake_wheel(tmp_path, "pyglet-1.5.0-py3-none-any.whl")
    assert any("two versions of pyglet" in p for p in dk.check_wheels([a, b, c]))
    d = fake_wheel(tmp_path, "numpy-2.2.6-cp312-cp312-manylinux_2_17_x86_64.whl")
    assert any("replace the device's build" in p for p in dk.check_wheels([a, b, d]))
    e = fake_wheel(tmp_path, "glcontext-3.2.0-cp311-cp311-manylinux_2_17_x86_64.whl")
    assert any("not a CPython 3.12" in p for p in dk.check_wheels([e]))


def test_the_kit_spec_is_consistent():
    names = [dk.normalize(n) for n, _ in dk.WHEELS]
    assert len(set(names)) == len(names)
    assert not set(names) & dk.NEVER_CARRY and not set(names) & dk.DEVICE_PACKAGES
    assert dk.NEVER_CARRY <= dk.DEVICE_PACKAGES
    assert {"numpy", "torch", "scipy", "pandas", "pytest", "imageio", "networkx", "six"} <= dk.DEVICE_PACKAGES


def test_manifest_lists_and_verifies_every_file(tmp_path):
    kit = tmp_path / "kit"
    (kit / "data").mkdir(parents=True)
    (kit / "data" / "a.tar.xz").write_bytes(b"abc")
    (kit / "w.whl").write_bytes(b"0" * 10)
    m = dk.write_manifest(kit, {"note": 1})
    assert [f["path"] for f in m["files"]] == ["data/a.tar.xz", "w.whl"] and m["total_bytes"] == 13
    assert json.loads((kit / "MANIFEST.json").read_text())["note"] == 1
    assert dk.verify_manifest(kit) == []
    (kit / "data" / "a.tar.xz").write_bytes(b"abd")
    (kit / "w.whl").unlink()
    assert dk.verify_manifest(kit, "data/") == ["data/a.tar.xz: differs from MANIFEST.json"]
    assert "w.whl: missing" in dk.verify_manifest(kit)


def test_models_root_link_or_rewrite(tmp_path):
    target = tmp_path / "subset" / "models"
    target.mkdir(parents=True)
    marker = tmp_path / "arc6d_synth.json"
    marker.write_text(json.dumps({"models_root": "/elsewhere", "generator_version": 3}))
    recorded = tmp_path / "work" / "shared" / "ycbv" / "models"
    assert "(link)" in dk.link_models_root(recorded, target, marker)
    assert recorded.resolve() == target.resolve()
    assert "exists" in dk.link_models_root(recorded, target, marker)
    assert "rewritten" in dk.link_models_root(recorded, target, marker, rewrite=True)
    info = json.loads(marker.read_text())
    assert info == {"models_root": str(target), "generator_version": 3}


def test_tree_bytes_counts_tracked_and_untracked_but_not_ignored(tmp_path):
    run = lambda *a: subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True)  # noqa: E731
    run("init", "-q")
    (tmp_path / ".gitignore").write_text("/.devkit/\n")
    (tmp_path / "tracked.txt").write_bytes(b"x" * 100)
    run("add", ".")
    (tmp_path / "new.txt").write_bytes(b"y" * 7)
    (tmp_path / ".devkit").mkdir()
    (tmp_path / ".devkit" / "big.whl").write_bytes(b"z" * 1000)
    assert dk.tree_bytes(tmp_path) == 100 + 7 + len("/.devkit/\n")
