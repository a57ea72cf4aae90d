"""Training frames of a YCB-Video copy in its own layout (bench.datasets.ycbv_train): image_sets/train.txt
under data/, data_syn/NNNNNN-* frames, a frame list, the keyframe.txt fallback, and a training run on it."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from bench.cli import main as bench_main
from bench.datasets.ycbv_train import YCBVideoTraining, open_training_set, read_frame_list
from bench.errors import InputError

SHARED = Path(__file__).resolve().parents[2] / "shared"
REAL = SHARED / "ycbv_real"
MODELS = SHARED / "ycbv" / "models"
FRAME = "0000/000001"
SUFFIXES = ("-color.png", "-depth.png", "-label.png", "-meta.mat")
TINY_TRAINING = (
    *("--batch", "1", "--resolution", "64x48", "--width", "8", "--num-matches", "20", "--non-matches", "2"),
    *("--eval-pairs", "1", "--threads", "1", "--no-progress"),
)
"""The smallest contrastive training `bench train-descriptors` runs (one pair per step, a width-8 net)."""

needs_real = pytest.mark.skipif(
    not (REAL / "data" / "0000").is_dir() or not MODELS.is_dir(),
    reason="needs ../shared/ycbv_real and ../shared/ycbv/models",
)


def _copy_root(tmp_path: Path, train_list: list[str] | None, syn: int, keyframes: bool = True) -> Path:
    """A YCB-Video-layout root: video 0000 of ycbv_real (linked), ``train.txt`` with ``train_list`` (None: no
    train.txt, only keyframe.txt), and ``syn`` data_syn frames (copies of real frames under data_syn names)."""
    root = tmp_path / "YCB_Video_Dataset"
    (root / "image_sets").mkdir(parents=True)
    (root / "data").mkdir()
    os.symlink(REAL / "data" / "0000", root / "data" / "0000")
    os.symlink(MODELS, root / "models")
    shutil.copy(REAL / "image_sets" / "classes.txt", root / "image_sets" / "classes.txt")
    if keyframes:
        (root / "image_sets" / "keyframe.txt").write_text("0000/000001\n0000/000002\n0000/000003\n")
    if train_list is not None:
        (root / "image_sets" / "train.txt").write_text("\n".join(train_list) + "\n")
    if syn:
        (root / "data_syn").mkdir()
        for n in range(syn):
            src = REAL / "data" / "0000" / f"{n + 1:06d}"
            for s in SUFFIXES:
                shutil.copy(f"{src}{s}", root / "data_syn" / f"{n:06d}{s}")
    return root


@needs_real
def test_train_list_plus_data_syn(tmp_path):
    root = _copy_root(tmp_path, ["0000/000004", "0000/000005"], syn=2)
    ds = open_training_set(root)
    assert isinstance(ds, YCBVideoTraining)
    assert ds.keys == ["0000/000004", "0000/000005", "data_syn/000000", "data_syn/000001"]
    syn = ds.frame("data_syn/000001")
    assert syn.meta_path == root / "data_syn" / "000001-meta.mat"
    assert syn.color_path == root / "data_syn" / "000001-color.png" and syn.has_images()
    real = ds.frame(0)
    assert real.color_path == root / "data" / "0000" / "000004-color.png"
    # the data_syn copy of real frame 000002 reads as that frame: same objects, poses, camera
    twin = YCBVideoTraining(REAL.parent / "ycbv_real", REAL / "image_sets" / "keyframe.txt").frame("0000/000002")
    assert [o.class_id for o in syn.objects] == [o.class_id for o in twin.objects]
    assert abs(syn.K - twin.K).max() == 0 and syn.color().shape == (480, 640, 3) and syn.label().max() > 0


@needs_real
def test_keyframe_fallback_and_frame_list(tmp_path, capsys):
    root = _copy_root(tmp_path, None, syn=1)
    ds = YCBVideoTraining(root)
    assert ds.keys == ["0000/000001", "0000/000002", "0000/000003", "data_syn/000000"]
    assert "train.txt not found" in capsys.readouterr().err
    frames = tmp_path / "frames.txt"
    frames.write_text("data/0000/000003\n\ndata_syn/000000\n")
    assert YCBVideoTraining(root, frames).keys == ["0000/000003", "data_syn/000000"]  # exactly the list
    frames.write_text("0000/000003\ndata_syn/0x1\n")
    with pytest.raises(InputError, match="line 2"):
        read_frame_list(frames)
    frames.write_text("0000/000003\n0000/000003\n")
    with pytest.raises(InputError, match="repeats line 1"):
        read_frame_list(frames)


def test_nothing_to_train_on_is_an_input_error(tmp_path):
    (tmp_path / "image_sets").mkdir()
    (tmp_path / "image_sets" / "classes.txt").write_text("002_master_chef_can\n")
    with pytest.raises(InputError, match="nothing to train on"):
        YCBVideoTraining(tmp_path)
    assert (
        bench_main(["train-descriptors", "--data-root", str(tmp_path), "--out", str(tmp_path / "o"), "--steps", "1"])
        == 2
    )


@needs_real
@pytest.mark.gl
def test_train_descriptors_on_a_ycb_video_copy(tmp_path):
    """`bench train-descriptors --data-root YCB_Video_Dataset` trains on train.txt's real frames and data_syn
    (a copy without image_sets/keyframe.txt: the test keyframes are not training data)."""
    root = _copy_root(tmp_path, ["0000/000004", "0000/000005"], syn=1, keyframes=False)
    out = tmp_path / "ckpt"
    assert (
        bench_main(
            [
                "train-descriptors",
                "--data-root",
                str(root),
                "--out",
                str(out),
                "--steps",
                "2",
                *TINY_TRAINING,
            ]
        )
        == 0
    )
    record = json.loads((out / "training.json").read_text())
    assert (out / "descriptor_net.pt").is_file() and record["steps"] == 2
    assert Path(record["data_root"]) == root


@needs_real
@pytest.mark.gl
def test_train_descriptors_on_shared_ycbv_real_as_it_is(tmp_path, capsys):
    """../shared/ycbv_real itself: no train.txt (keyframe.txt fallback, said on stderr), and ``models`` a file
    holding the relative path of the models folder (what a copy leaves of a symbolic link)."""
    ds = open_training_set(REAL)
    assert len(ds) == 60 and ds.models_root.resolve() == MODELS.resolve()
    out = tmp_path / "ckpt"
    keys = tmp_path / "train.txt"
    keys.write_text("0001/000001\n0002/000001\n")  # training videos only
    assert (
        bench_main(
            [
                "train-descriptors",
                "--data-root",
                str(REAL),
                "--keyframes",
                str(keys),
                "--out",
                str(out),
                "--steps",
                "1",
                *TINY_TRAINING,
            ]
        )
        == 0
    )
    assert json.loads((out / "training.json").read_text())["steps"] == 1
