"""AUC tables: class rows, the pooled ALL row, the class-mean MEAN row, symmetric sets, Table-I deltas."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from metrics import BOP_SYMMETRIC, POSECNN_SYMMETRIC, auc_table, auc_table_delta, symmetric_set

INF = np.inf
NAMES = [f"{i:03d}_object" for i in range(1, 22)]


@pytest.fixture
def crafted() -> pd.DataFrame:
    # class 1 (not symmetric for PoseCNN): one instance; class 13 (bowl, symmetric): three instances.
    return pd.DataFrame(
        {
            "class_id": [13, 1, 13, 13],
            "add": [INF, 0.05, INF, INF],
            "adds": [0.06, 0.01, 0.02, INF],
        }
    )


def row(table: pd.DataFrame, name: str) -> dict:
    return table.set_index("object").loc[name].to_dict()


def test_columns_and_row_order(crafted):
    t = auc_table(crafted, NAMES)
    assert list(t.columns) == ["object", "ADD", "ADD-S", "ADD(-S)", "<2cm"]
    assert list(t["object"]) == ["001_object", "013_object", "ALL", "MEAN"]


def test_class_rows_by_hand(crafted):
    t = auc_table(crafted, NAMES)
    assert row(t, "001_object") == pytest.approx({"ADD": 100.0, "ADD-S": 100.0, "ADD(-S)": 100.0, "<2cm": 100.0})
    # class 13 ADD-S [.02, .06, inf]: (.02/3 + .04*2/3 + .04*2/3) / .1 = 60; symmetric so ADD(-S) = ADD-S;
    # 0.02 is not < 2 cm.
    assert row(t, "013_object") == pytest.approx({"ADD": 0.0, "ADD-S": 60.0, "ADD(-S)": 60.0, "<2cm": 0.0})


def test_all_is_pooled_and_differs_from_mean(crafted):
    t = auc_table(crafted, NAMES)
    # pooled ADD [.05, inf, inf, inf] -> 25; ADD-S [.01, .02, .06, inf] -> (.0025+.005+.03+.03)/.1 = 67.5;
    # ADD(-S) uses ADD for class 1 and ADD-S for class 13: [.05, .02, .06, inf] -> 57.5; <2cm 1/4.
    assert row(t, "ALL") == pytest.approx({"ADD": 25.0, "ADD-S": 67.5, "ADD(-S)": 57.5, "<2cm": 25.0})
    assert row(t, "MEAN") == pytest.approx({"ADD": 50.0, "ADD-S": 80.0, "ADD(-S)": 80.0, "<2cm": 50.0})


def test_symmetric_set_changes_add_or_adds(crafted):
    assert row(auc_table(crafted, NAMES, symmetric=BOP_SYMMETRIC), "ALL")["ADD(-S)"] == pytest.approx(67.5)
    no_sym = auc_table(crafted, NAMES, symmetric=())
    assert row(no_sym, "013_object")["ADD(-S)"] == 0.0
    assert row(no_sym, "ALL")["ADD(-S)"] == pytest.approx(25.0)


def test_forced_classes_without_instances_are_nan_and_left_out_of_mean(crafted):
    t = auc_table(crafted, NAMES, classes=[13, 2, 1])
    assert list(t["object"]) == ["001_object", "002_object", "013_object", "ALL", "MEAN"]
    assert t.set_index("object").loc["002_object", ["ADD", "ADD-S"]].isna().all()
    assert row(t, "MEAN")["ADD-S"] == pytest.approx(80.0)


def test_misses_as_nan_and_float_class_ids(crafted):
    as_nan = crafted.assign(add=crafted["add"].replace(INF, np.nan), class_id=crafted["class_id"].astype(float))
    pd.testing.assert_frame_equal(auc_table(as_nan, NAMES), auc_table(crafted, NAMES))


def test_bad_input_rejected(crafted):
    with pytest.raises(ValueError, match="adds"):
        auc_table(crafted.drop(columns="adds"), NAMES)
    with pytest.raises(ValueError, match="class_id 22"):
        auc_table(crafted.assign(class_id=[22, 1, 13, 13]), NAMES)


def test_symmetric_sets():
    assert POSECNN_SYMMETRIC == {13, 16, 19, 20, 21}
    assert BOP_SYMMETRIC == {1, 13, 14, 16, 18, 19, 20, 21}
    assert symmetric_set("PoseCNN") is POSECNN_SYMMETRIC and symmetric_set("bop") is BOP_SYMMETRIC
    with pytest.raises(ValueError, match="unknown symmetric set"):
        symmetric_set("densefusion")


def test_delta_table(crafted):
    init = auc_table(crafted, NAMES)
    better = crafted.assign(add=[0.05, 0.05, INF, INF])
    refined = auc_table(better, NAMES)
    d = auc_table_delta(init, refined)
    assert list(d.columns) == [
        "object",
        "init ADD",
        "init ADD-S",
        "refined ADD",
        "delta ADD",
        "refined ADD-S",
        "delta ADD-S",
    ]
    # class 13 ADD goes from [inf]*3 (0) to [.05, inf, inf] (1/3 over the whole range): +33.3
    r = d.set_index("object").loc["013_object"]
    assert r["init ADD"] == 0.0 and r["delta ADD"] == pytest.approx(100 / 3)
    assert (d["delta ADD-S"] == 0).all()
    with pytest.raises(ValueError, match="same objects"):
        auc_table_delta(init, refined.iloc[::-1])


def test_metrics_imports_neither_torch_nor_bench():
    # Static check of every import in metrics/ (fast; a subprocess import costs seconds on a shared machine).
    import ast
    from pathlib import Path

    import metrics

    forbidden = {"torch", "bench", "refiner"}
    found = []
    for path in Path(metrics.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            found += [(path.name, n) for n in names if n.split(".")[0] in forbidden]
    assert found == []
