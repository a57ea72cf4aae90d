"""scripts/real_frames_report.py: refined - init figures with the acceptance check on (the kept poses) and off
(the optimiser's poses), and its one-line refusal of a folder without a run."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("real_frames_report", REPO / "scripts" / "real_frames_report.py")
report = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(report)


def test_summary_separates_the_kept_and_the_optimised_poses():
    # three objects of class 1: the optimiser moves all three; the check keeps only the one it improved
    df = pd.DataFrame(
        {
            "class_id": [1, 1, 1],
            "add_init": [0.02, 0.02, 0.02],
            "adds_init": [0.01, 0.01, 0.01],
            "add_refined": [0.005, 0.02, 0.02],
            "adds_refined": [0.004, 0.01, 0.01],
            "accepted": [True, False, False],
            "accept_basis": ["depth+edge"] * 3,
        }
    )
    add_opt, adds_opt = np.array([0.005, 0.09, 0.08]), np.array([0.004, 0.06, 0.05])
    s = report.summarize(df, add_opt, adds_opt, ["a"])
    on, off = s["on"], s["off"]
    assert (on["closer"], on["farther"], on["kept"], on["checked"]) == (1, 0, 1, 3)
    assert (off["closer"], off["farther"]) == (1, 2)
    assert on["ADD ALL"] > 0 > off["ADD ALL"] and on["ADD-S MEAN"] > 0 > off["ADD-S MEAN"]
    assert s["median_add_init_mm"] == 20.0 and off["median_add_mm"] == 80.0
    table = report.markdown({"r": s})
    assert "| r | on |" in table and "| r | off |" in table and "1 / 3" in table


def test_a_folder_without_a_run_is_refused_in_one_line(tmp_path, capsys):
    assert report.main([str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "instances.parquet" in err[0]
