"""`bench train-descriptors` / `bench fuse` argument handling: bad input is an InputError, not a traceback."""

from __future__ import annotations

import pytest

from bench.cli import main as bench_main
from bench.errors import InputError
from bench.fuse import _class_ids
from bench.paths import ycbv_dir
from bench.train import _split_frames, parse_resolution


def test_parse_resolution():
    assert parse_resolution("320x240") == (320, 240)
    for bad in ("320", "axb", "16x16"):
        with pytest.raises(InputError, match="--resolution"):
            parse_resolution(bad)


def test_held_out_split_is_every_tenth_frame():
    train, held = _split_frames(25)
    assert held == [9, 19] and len(train) == 23 and not set(train) & set(held)
    assert _split_frames(3) == ([0, 1, 2], [2])  # tiny sets still get one held-out frame


def test_class_selection_by_name_or_id():
    names = ["002_master_chef_can", "003_cracker_box", "011_banana"]
    assert _class_ids(None, names) == [1, 2, 3]
    assert _class_ids("011_banana, 1", names) == [3, 1]
    with pytest.raises(InputError, match="--classes"):
        _class_ids("999", names)


def test_missing_inputs_exit_with_status_2(tmp_path, capsys):
    assert bench_main(["fuse", "--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    assert (
        bench_main(["train-descriptors", "--data-root", str(tmp_path), "--out", str(tmp_path / "o"), "--steps", "0"])
        == 2
    )
    capsys.readouterr()
    assert (
        bench_main(["train-descriptors", "--data-root", str(tmp_path), "--out", str(tmp_path / "o"), "--width", "4"])
        == 2
    )
    assert "--width" in capsys.readouterr().err
    assert (
        bench_main(
            ["train-descriptors", "--data-root", str(tmp_path), "--out", str(tmp_path / "o"), "--antialias-prob", "1.5"]
        )
        == 2
    )
    assert "--antialias-prob" in capsys.readouterr().err


def test_fuse_frame_views_need_images(tmp_path, capsys):
    """--frame-views on evaluation-only data (../shared/ycbv has no images) names the missing colour file."""

    from bench.pipeline import default_checkpoint

    ycbv = ycbv_dir()
    if not ycbv.is_dir() or default_checkpoint() is None:
        pytest.skip("needs ../shared/ycbv and the reference checkpoint")
    argv = [
        "fuse",
        "--checkpoint",
        str(default_checkpoint()),
        "--data-root",
        str(ycbv),
        "--classes",
        "1",
        "--views",
        "0",
        "--frame-views",
        "2",
        "--out",
        str(tmp_path / "f"),
        "--threads",
        "1",
        "--no-figure",
    ]
    assert bench_main(argv) == 2
    err = capsys.readouterr().err
    assert "--frame-views" in err and "-color.png" in err
    assert bench_main(argv[:-7] + ["--views", "0", "--out", str(tmp_path / "g")]) == 2  # nothing to fuse
    assert "not both 0" in capsys.readouterr().err


@pytest.mark.slow
def test_sigterm_saves_the_finished_steps_and_exits_143(tmp_path):
    """A SIGTERM'd training run finishes its step, writes last.pt (not only every --save-every) and exits 143;
    --resume then continues from that step."""
    import os
    import re
    import signal
    import subprocess
    import sys
    import threading
    import time

    import torch

    from bench.synth import ensure_default_dataset

    root = ensure_default_dataset()
    out = tmp_path / "ckpt"
    cmd = [
        sys.executable,
        "-m",
        "bench.cli",
        "train-descriptors",
        "--data-root",
        str(root),
        "--out",
        str(out),
        "--steps",
        "100000",
        "--save-every",
        "100000",
        "--resolution",
        "64x48",
        "--width",
        "8",
        "--depth",
        "18",
        "--num-matches",
        "50",
        "--non-matches",
        "5",
        "--eval-pairs",
        "1",
        "--threads",
        "1",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ, "LP_NUM_THREADS": "1"}
    )
    err = bytearray()

    def read_stderr():
        for chunk in iter(lambda: proc.stderr.read1(4096), b""):
            err.extend(chunk)

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    deadline = time.monotonic() + 120
    while not re.search(rb"\| +[1-9][0-9]*/100000", bytes(err)):  # the progress bar has counted a step
        assert proc.poll() is None, err.decode(errors="replace")
        assert time.monotonic() < deadline, "training did not start"
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 143
    reader.join(timeout=5)
    assert b"SIGTERM" in err and b"--resume" in err
    state = torch.load(out / "last.pt", weights_only=True)
    assert state["step"] >= 1 and len(state["history"]) == state["step"]
    assert not (out / "descriptor_net.pt").exists()  # no export / evaluation after a signal


def test_objective_argument_errors_name_the_option(tmp_path, capsys):
    out = str(tmp_path / "o")
    assert bench_main(["train-descriptors", "--out", out]) == 2  # contrastive needs data
    assert "--data-root" in capsys.readouterr().err
    assert bench_main(["train-descriptors", "--objective", "coords", "--out", out, "--descriptor-dim", "8"]) == 2
    assert "--descriptor-dim" in capsys.readouterr().err
    assert (
        bench_main(
            ["train-descriptors", "--objective", "coords", "--out", out, "--steps", "10", "--warmup-steps", "10"]
        )
        == 2
    )
    assert "--warmup-steps" in capsys.readouterr().err
    assert (
        bench_main(
            ["train-descriptors", "--objective", "coords", "--out", out, "--val-root", str(tmp_path / "nothing")]
        )
        == 2
    )
    assert "--val-root" in capsys.readouterr().err


@pytest.mark.parametrize("command, options", [("train-descriptors", "TrainOptions"), ("fuse", "FuseConfig")])
def test_cli_defaults_are_the_config_dataclass_defaults(command, options, tmp_path):
    """Every option of the command is a field of its config dataclass, and parsing no options gives the
    dataclass's defaults (one home per default)."""
    import argparse
    import dataclasses
    import importlib

    module = importlib.import_module("bench.train" if command == "train-descriptors" else "bench.fuse")
    cls = getattr(module, options)
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    required = ["--out", str(tmp_path)] if command == "train-descriptors" else ["--checkpoint", str(tmp_path)]
    args = parser.parse_args(required)
    assert set(vars(args)) == {f.name for f in dataclasses.fields(cls)}
    first = dataclasses.fields(cls)[0].name
    assert cls.from_args(args) == cls(**{first: tmp_path})


def test_training_defaults_have_one_home():
    """The library's configs and the CLI read the same torch-free defaults."""
    from bench.fuse import FuseConfig
    from bench.train import TrainOptions
    from refiner import training_defaults as hp
    from refiner.abstraction.fusion import DEFAULT_NUM_VOXELS
    from refiner.abstraction.loss import LossConfig
    from refiner.abstraction.pairs import PairConfig
    from refiner.abstraction.training import TrainConfig

    t, loss, pairs = TrainConfig(), LossConfig(), PairConfig()
    assert (t.lr, t.weight_decay, t.pairs_per_step) == (
        hp.default_lr("contrastive"),
        hp.WEIGHT_DECAY,
        hp.PAIRS_PER_STEP,
    )
    opts = TrainOptions(out="o")
    assert (opts.margin, opts.non_matches, opts.non_match_scope) == (
        loss.margin,
        loss.non_matches_per_match,
        loss.non_match_scope,
    )
    assert (opts.num_matches, opts.antialias_prob, opts.batch) == (
        pairs.num_matches,
        pairs.antialias_prob,
        t.pairs_per_step,
    )
    assert opts.effective_lr() == 1e-4 and TrainOptions(out="o", objective="coords").effective_lr() == 1e-3
    assert TrainOptions(out="o", lr=3e-4).effective_lr() == 3e-4
    assert FuseConfig(checkpoint="c").voxels == DEFAULT_NUM_VOXELS == 5000


def test_segmentation_objective_defaults_have_one_home():
    """The segmentation objective's defaults (script-era values) come from refiner.training_defaults, and the
    CLI's objective list is the library's."""
    import inspect

    from bench import paths, train
    from refiner import training_defaults as hp
    from refiner.abstraction import loss, training

    seg = train.TrainOptions(out="o", objective="segmentation")
    assert seg.effective_lr() == hp.default_lr("segmentation") == 3e-4
    assert seg.boundary_weight == hp.BOUNDARY_WEIGHT == loss.DEFAULT_BOUNDARY_WEIGHT == 4.0
    defaults = inspect.signature(training.SegmentationTrainer).parameters
    assert (defaults["boundary_weight"].default, defaults["boundary_px"].default) == (4.0, hp.BOUNDARY_PX)
    assert (
        seg.effective_stream_seed() == 2000
        and train.TrainOptions(
            out="o",
            objective="coords",
        ).effective_stream_seed()
        == 1000
    )
    assert train.TrainOptions(out="o").effective_stream_seed() is None
    assert train.TrainOptions(out="o", objective="segmentation", stream_seed=7).effective_stream_seed() == 7
    assert train.OBJECTIVES == training.OBJECTIVES
    assert train.exported_name("segmentation") == paths.SEGMENTATION_CHECKPOINT_NAME == "segmentation_net.pt"
    assert train.exported_name("coords") == train.exported_name("contrastive") == "descriptor_net.pt"


def _export_net(path, num_classes=22, seed=3, as_training_state=False):
    """A small network saved as an inference export, or (``as_training_state``) as a trainer's last.pt."""
    import torch

    from refiner.abstraction.network import DescriptorNet
    from refiner.abstraction.training import CoordinateTrainer, export_weights

    torch.manual_seed(seed)
    net = DescriptorNet(descriptor_dim=3, num_classes=num_classes, depth=18, width=8)
    if as_training_state:
        return CoordinateTrainer(net, None).save(path)
    return export_weights(
        {"net_config": dict(net.config), "model": net.state_dict(), "step": 0, "extra": {}, "objective": "coords"}, path
    )


@pytest.mark.parametrize("as_training_state", [False, True], ids=["export", "last.pt"])
def test_init_weights_are_the_segmentation_trainers_weights_at_step_0(tmp_path, as_training_state):
    """--init-weights gives the network (its architecture, not --width/--depth) and exactly its weights."""
    import torch

    from bench.train import TrainOptions, _build_trainer

    init = _export_net(tmp_path / "init.pt", as_training_state=as_training_state)
    opts = TrainOptions(out=tmp_path / "o", objective="segmentation", init_weights=init, width=64, depth=34)
    trainer, dataset, held, split = _build_trainer(opts, opts.effective_lr(), 64, 48)
    assert type(trainer).__name__ == "SegmentationTrainer" and trainer.step_count == 0
    assert (dataset, held, split) == (None, None, None) and trainer.boundary_weight == 4.0
    saved = torch.load(init, weights_only=True)
    assert dict(trainer.net.config) == saved["net_config"] and trainer.net.config["width"] == 8
    mine = trainer.net.state_dict()
    assert set(mine) == set(saved["model"])
    for k, v in saved["model"].items():
        assert torch.equal(mine[k].float(), v.float()), k
    opts.init_weights = _export_net(tmp_path / "other.pt", seed=4)  # another file, other weights
    again = _build_trainer(opts, opts.effective_lr(), 64, 48)[0].net.state_dict()
    assert any(not torch.equal(again[k], mine[k]) for k in mine if mine[k].is_floating_point())


def test_coords_objective_fine_tunes_init_weights(tmp_path):
    """--objective coords with --init-weights starts from exactly that network; one of another output width is
    refused (it could not regress 3 coordinates)."""
    import torch

    from bench.errors import InputError
    from bench.train import TrainOptions, _build_trainer
    from refiner.abstraction.network import DescriptorNet
    from refiner.abstraction.training import export_weights

    init = _export_net(tmp_path / "init.pt")
    opts = TrainOptions(out=tmp_path / "o", objective="coords", init_weights=init, width=64, depth=34)
    trainer = _build_trainer(opts, opts.effective_lr(), 64, 48)[0]
    assert type(trainer).__name__ == "CoordinateTrainer" and trainer.net.config["width"] == 8
    saved = torch.load(init, weights_only=True)["model"]
    mine = trainer.net.state_dict()
    assert all(torch.equal(mine[k].float(), v.float()) for k, v in saved.items())
    wide = DescriptorNet(descriptor_dim=8, num_classes=22, depth=18, width=8)
    opts.init_weights = export_weights(
        {
            "net_config": dict(wide.config),
            "model": wide.state_dict(),
            "step": 0,
            "extra": {},
            "objective": "contrastive",
        },
        tmp_path / "d8.pt",
    )
    with pytest.raises(InputError, match="regresses 3 coordinates"):
        _build_trainer(opts, opts.effective_lr(), 64, 48)


def test_bad_init_weights_are_a_one_line_error_naming_the_flag(tmp_path, capsys):
    out = str(tmp_path / "o")
    seg = ["train-descriptors", "--objective", "segmentation", "--out", out, "--steps", "2"]
    garbage = tmp_path / "notes.pt"
    garbage.write_text("not a checkpoint\n")
    import torch

    torch.save({"weights": torch.zeros(2)}, tmp_path / "other_format.pt")
    cases = [
        (seg, "--init-weights"),  # missing
        (seg + ["--init-weights", str(tmp_path / "nothing.pt")], "checkpoint not found"),
        (seg + ["--init-weights", str(garbage)], "torch cannot read it"),
        (seg + ["--init-weights", str(tmp_path / "other_format.pt")], "not an arc6d descriptor checkpoint"),
        (seg + ["--init-weights", str(_export_net(tmp_path / "c4.pt", num_classes=4))], "segments 4 classes"),
        (
            [
                "train-descriptors",
                "--objective",
                "contrastive",
                "--data-root",
                str(tmp_path),
                "--out",
                out,
                "--init-weights",
                str(_export_net(tmp_path / "c22.pt")),
            ],
            "only the segmentation and coords objectives",
        ),
        (
            [
                "train-descriptors",
                "--objective",
                "coords",
                "--out",
                out,
                "--init-weights",
                str(tmp_path / "nothing.pt"),
            ],
            "checkpoint not found",
        ),
        (seg + ["--init-weights", str(tmp_path / "c22.pt"), "--boundary-weight", "-1"], "--boundary-weight"),
    ]
    for argv, expected in cases:
        assert bench_main(argv) == 2, argv
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], err
        flag = "--boundary-weight" if "--boundary-weight" in argv else "--init-weights"
        assert f"field '{flag}'" in lines[0] and lines[0].startswith("bench train-descriptors: error: "), err
    assert not (tmp_path / "o" / "last.pt").exists()
