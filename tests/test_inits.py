"""bench.inits: every initialization format on small files written here, matching, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from bench.datasets import YCBVideo
from bench.datasets.ycbv_write import write_meta_mat
from bench.errors import InputError
from bench.inits import BOPRow, load_init, read_bop_csv, write_bop_csv, write_heatmaps_csv
from bench.inits.bop import bop_model_center
from refiner.geometry import axis_angle_to_rot, make_T, quat_to_rot, rot_to_quat, rotation_angle_rad

K = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1.0]])
CLASSES = ["002_master_chef_can", "003_cracker_box", "004_sugar_box"]
KEYS = ["0048/000001", "0048/000007", "0049/000003"]
GT_CLASSES = [[1, 2, 3], [2], [3, 1]]


def _pose(angle: float, t) -> np.ndarray:
    return make_T(axis_angle_to_rot(np.array([0.2, 0.9, -0.4]), angle), np.asarray(t, dtype=float))


@pytest.fixture
def ds(tmp_path) -> YCBVideo:
    root = tmp_path / "ds"
    (root / "image_sets").mkdir(parents=True)
    (root / "image_sets" / "classes.txt").write_text("\n".join(CLASSES) + "\n")
    (root / "image_sets" / "keyframe.txt").write_text("\n".join(KEYS) + "\n")
    for n, (key, ids) in enumerate(zip(KEYS, GT_CLASSES)):
        T = np.stack([_pose(0.2 * n + 0.1 * j, [0.05 * j, 0.01, 0.7 + 0.05 * n]) for j in range(len(ids))])
        write_meta_mat(root / "data" / f"{key}-meta.mat", ids, T, K)
    for i, name in enumerate(CLASSES):
        (root / "models" / name).mkdir(parents=True)
        # asymmetric box-like points so that the bbox centre is far from the origin
        pts = np.random.default_rng(i).uniform([-0.02, -0.01, 0.0], [0.06, 0.03, 0.09], size=(30, 3))
        np.savetxt(root / "models" / name / "points.xyz", pts, fmt="%.6f")
    return YCBVideo(root)


def _row(T: np.ndarray) -> np.ndarray:
    return np.concatenate([rot_to_quat(T[:3, :3]), T[:3, 3]])


def test_posecnn_toolbox_file_with_rois(ds, tmp_path):
    d = tmp_path / "ycb" / "results_PoseCNN_RSS2018"
    d.mkdir(parents=True)
    T_rgb, T_icp = _pose(0.5, [0.1, 0, 0.8]), _pose(0.52, [0.1, 0.001, 0.8])
    rois = np.array([[0, 3, 0.9, 10, 20, 30, 40], [0, 2, 0.8, 1, 2, 3, 4]], dtype=np.float32)  # N x 7, class in col 2
    poses = np.stack([_row(T_rgb), np.zeros(7)])
    poses_icp = np.stack([_row(T_icp), np.zeros(7)])
    scipy.io.savemat(str(d / "000000.mat"), {"rois": rois, "poses": poses, "poses_icp": poses_icp})
    frame = ds.frame(0)
    rgb = load_init(f"posecnn:{d}", ds).estimates(frame)
    icp = load_init(f"posecnn-icp:{d}", ds).estimates(frame)
    assert set(rgb) == {1, 2, 3}
    assert rgb[1] is None  # no roi of class 1: a miss
    assert rgb[2] is None  # all-zero pose row: a failure
    np.testing.assert_allclose(rgb[3], T_rgb, atol=1e-12)
    np.testing.assert_allclose(icp[3], T_icp, atol=1e-12)


def test_posecnn_default_folder_under_data_root_and_rois_n_by_6(ds):
    d = Path(ds.root) / "results_PoseCNN_RSS2018"
    d.mkdir()
    T = _pose(0.3, [0, 0, 0.9])
    scipy.io.savemat(
        str(d / "000001.mat"),
        {"rois": np.array([[0, 2, 0.9, 1, 2, 3]]), "poses": _row(T)[None], "poses_icp": _row(T)[None]},
    )
    src = load_init("posecnn-icp", ds)
    assert src.directory == d
    np.testing.assert_allclose(src.estimates(ds.frame(1))[2], T, atol=1e-12)
    info = src.describe()
    assert info["files"] == 1 and len(info["sha256"]) == 64 and info["field"] == "poses_icp"


def test_simple_format_matching_and_normalisation(ds, tmp_path):
    d = tmp_path / "simple"
    d.mkdir()
    T1, T3 = _pose(0.1, [0, 0.02, 0.7]), _pose(0.9, [0.01, 0, 0.75])
    row3 = _row(T3)
    row3[:4] *= 1.005  # within QUAT_NORM_TOLERANCE: normalised, not rejected
    # an extra class (2) that is not in the frame's GT is ignored; rows order differs from GT order
    scipy.io.savemat(
        str(d / "0002.mat"), {"class_ids": np.array([[3, 2, 1]]), "poses": np.stack([row3, _row(T1), _row(T1)])}
    )
    est = load_init(f"simple:{d}", ds).estimates(ds.frame(2))
    assert sorted(est) == [1, 3]
    np.testing.assert_allclose(est[3], T3, atol=1e-12)
    np.testing.assert_allclose(est[1], T1, atol=1e-12)


def test_missing_result_file_is_an_error_unless_miss_option(ds, tmp_path):
    d = tmp_path / "simple"
    d.mkdir()
    with pytest.raises(InputError, match="0001.mat.*missing=miss"):
        load_init(f"simple:{d}", ds).estimates(ds.frame(1))
    est = load_init(f"simple:{d},missing=miss", ds).estimates(ds.frame(1))
    assert est == {2: None}
    with pytest.raises(InputError, match="not found"):
        load_init(f"simple:{tmp_path / 'nope'}", ds)


@pytest.mark.parametrize(
    "fields, field, message",
    [
        ({"poses": np.array([[np.nan, 0, 0, 0, 0, 0, 1]])}, "poses", "row 0: NaN"),
        ({"poses": np.array([[0.5, 0.5, 0, 0, 0, 0, 1]])}, "poses", "norm 0.7071"),
        ({"poses": np.array([[1.0, 0, 0, 0, 0]])}, "poses", "N x 7"),
        ({"class_ids": np.array([[7]])}, "class_ids", "unknown class id 7"),
        ({"class_ids": np.array([[1, 2]])}, "poses", "1 pose rows for 2 class ids"),
        ({"class_ids": None}, "class_ids", "missing"),
        (
            {"poses": np.array([[0.0, 0, 0, 0, 0.1, 0, 1]])},
            "poses",
            "row 0: zero quaternion with a non-zero translation",
        ),
    ],
)
def test_simple_bad_input_names_file_and_field(ds, tmp_path, fields, field, message):
    d = tmp_path / "simple"
    d.mkdir()
    content = {"class_ids": np.array([[2]]), "poses": np.array([[1.0, 0, 0, 0, 0, 0, 1]])}
    content.update(fields)
    path = d / "0001.mat"
    scipy.io.savemat(str(path), {k: v for k, v in content.items() if v is not None})
    with pytest.raises(InputError, match=message) as err:
        load_init(f"simple:{d}", ds).estimates(ds.frame(1))
    assert err.value.path == str(path) and err.value.field == field


def test_corrupt_result_file(ds, tmp_path):
    d = tmp_path / "simple"
    d.mkdir()
    (d / "0000.mat").write_bytes(b"\x00garbage")
    with pytest.raises(InputError, match="corrupt") as err:
        load_init(f"simple:{d}", ds).estimates(ds.frame(0))
    assert err.value.path.endswith("0000.mat")


def test_posecnn_rois_pose_count_mismatch(ds, tmp_path):
    d = tmp_path / "pc"
    d.mkdir()
    scipy.io.savemat(
        str(d / "000000.mat"),
        {
            "rois": np.array([[0, 1, 1, 1, 1, 1], [0, 2, 1, 1, 1, 1]]),
            "poses": np.array([[1.0, 0, 0, 0, 0, 0, 1]]),
            "poses_icp": np.zeros((2, 7)),
        },
    )
    with pytest.raises(InputError) as err:
        load_init(f"posecnn:{d}", ds).estimates(ds.frame(0))
    assert err.value.field == "poses"
    assert load_init(f"posecnn-icp:{d}", ds).estimates(ds.frame(0))[1] is None


def test_bop_csv_shift_against_hand_computation(ds, tmp_path):
    # 90 degrees about z; model 3 (004_sugar_box); hand computation of t_ycbv = t_bop/1000 - R c
    pts = ds.model_points(3)
    c = (pts.min(axis=0) + pts.max(axis=0)) / 2
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    t_bop_mm = np.array([100.0, -50.0, 800.0])
    expected_t = np.array([0.1 + c[1], -0.05 - c[0], 0.8 - c[2]])  # R c = (-c_y, c_x, c_z)
    path = tmp_path / "m_ycbv-test.csv"
    path.write_text(
        "scene_id,im_id,obj_id,score,R,t,time\n"
        f"48,1,3,0.9,{' '.join(map(str, R.reshape(-1)))},{' '.join(map(str, t_bop_mm))},0.5\n"
        f"48,1,3,0.2,1 0 0 0 1 0 0 0 1,0 0 500,0.5\n"  # lower score: ignored
        f"48,1,2,0.7,1 0 0 0 1 0 0 0 1,0 0 500,0.5\n"
    )
    est = load_init(f"bop:{path}", ds).estimates(ds.frame(0))
    np.testing.assert_allclose(est[3][:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(est[3][:3, 3], expected_t, atol=1e-12)
    np.testing.assert_allclose(est[2][:3, 3], np.array([0, 0, 0.5]) - bop_model_center(ds.model_points(2)), atol=1e-12)
    assert est[1] is None
    with pytest.raises(InputError, match="no row for keyframe 0048/000007"):
        load_init(f"bop:{path}", ds).estimates(ds.frame(1))
    assert load_init(f"bop:{path},missing=miss", ds).estimates(ds.frame(1)) == {2: None}


def test_bop_csv_round_trip(ds, tmp_path):
    rows = [
        BOPRow(48, 1, 3, 0.8, _pose(1.1, [0.03, -0.02, 0.9]), 0.25),
        BOPRow(49, 3, 1, 0.5, _pose(-0.4, [0, 0, 1.1])),
    ]
    path = write_bop_csv(rows, tmp_path / "arc6d_ycbv-test.csv", ds)
    assert path.read_text().splitlines()[0] == "scene_id,im_id,obj_id,score,R,t,time"
    back = read_bop_csv(path, num_classes=3)
    score, R, t_mm = back[(48, 1)][3]
    assert score == 0.8
    np.testing.assert_allclose(R, rows[0].T_cam_obj[:3, :3], atol=1e-12)
    src = load_init(f"bop:{path},missing=miss", ds)
    np.testing.assert_allclose(src.estimates(ds.frame(0))[3], rows[0].T_cam_obj, atol=1e-12)
    np.testing.assert_allclose(src.estimates(ds.frame(2))[1], rows[1].T_cam_obj, atol=1e-12)
    assert src.describe()["images"] == 2


@pytest.mark.parametrize(
    "line, field, message",
    [
        ("48,1,3,0.9,1 0 0 0 1 0 0 0,0 0 1,0", "R", "9 values"),
        ("48,1,3,0.9,2 0 0 0 1 0 0 0 1,0 0 1,0", "R", "not a rotation"),
        ("48,1,9,0.9,1 0 0 0 1 0 0 0 1,0 0 1,0", "obj_id", "unknown class id 9"),
        ("48,1,3,0.9,1 0 0 0 1 0 0 0 1,0 nan 1,0", "R/t", "NaN"),
        ("48,1,3,0.9,1 0 0 0 1 0 0 0 1,0 1,0", "t", "3 values"),
        ("-48,1,3,0.9,1 0 0 0 1 0 0 0 1,0 0 1,0", "scene_id", "negative id -48"),
        ("48,-1,3,0.9,1 0 0 0 1 0 0 0 1,0 0 1,0", "im_id", "negative id -1"),
        ("48,1,3,0.9,1 0 0 0 1 0 0 0 1,0 0 1,fast", "time", "'fast' is not a number"),
        ("48,1,3,0.9,1 0 0 0 1 0 0 0 1,0 0 1,inf", "time", "finite"),
        ("48,1,3,nan,1 0 0 0 1 0 0 0 1,0 0 1,0", "score", "finite"),
        ("48,x,3,0.9,1 0 0 0 1 0 0 0 1,0 0 1,0", "im_id", "not an integer"),
    ],
)
def test_bop_bad_rows(ds, tmp_path, line, field, message):
    path = tmp_path / "bad.csv"
    path.write_text("scene_id,im_id,obj_id,score,R,t,time\n" + line + "\n")
    with pytest.raises(InputError, match=message) as err:
        load_init(f"bop:{path}", ds)
    assert err.value.path == str(path) and err.value.field == field and "line 2" in str(err.value)


def test_bop_csv_bom_accepted_and_non_utf8_rejected(ds, tmp_path):
    path = tmp_path / "r.csv"
    row = "48,1,3,0.9,1 0 0 0 1 0 0 0 1,0 0 700,0.5\r\n"
    path.write_bytes(b"\xef\xbb\xbf" + ("scene_id,im_id,obj_id,score,R,t,time\r\n" + row).encode())
    assert load_init(f"bop:{path}", ds).rows[(48, 1)][3][0] == 0.9
    path.write_bytes(b"scene_id,im_id,obj_id,score,R,t,time\n48,1,3,0.9\xff\n")
    with pytest.raises(InputError, match="not UTF-8 text .byte 47") as err:
        load_init(f"bop:{path}", ds)
    assert err.value.path == str(path)


def test_heatmaps_non_utf8_is_one_line_error(ds, tmp_path):
    d = tmp_path / "hm"
    d.mkdir()
    (d / "000001.csv").write_bytes(b"class_id,qw,qx,qy,qz,tx,ty,tz\n2,1,0,0,0,0,0,\xe91\n")
    with pytest.raises(InputError, match="000001.csv: result file is not UTF-8"):
        load_init(f"heatmaps:{d}", ds).estimates(ds.frame(1))


def test_bop_bad_header(ds, tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("scene,im,obj\n")
    with pytest.raises(InputError, match="header") as err:
        load_init(f"bop:{path}", ds)
    assert err.value.field == "header"


def test_heatmaps_format(ds, tmp_path):
    d = tmp_path / "hm"
    T2 = _pose(0.7, [0.02, 0.03, 0.6])
    write_heatmaps_csv(d / "000001.csv", [2], T2[None])
    write_heatmaps_csv(d / "000002.csv", [], np.zeros((0, 4, 4)))  # header only: no detections
    src = load_init(f"heatmaps:{d}", ds)
    np.testing.assert_allclose(src.estimates(ds.frame(1))[2], T2, atol=1e-12)
    assert src.estimates(ds.frame(2)) == {3: None, 1: None}
    (d / "000000.csv").write_text("class_id,qw,qx,qy,qz,tx,ty,tz\n1,0,0,0,0,0,0,0\n2,1,0,0,0,0,0,x\n")
    with pytest.raises(InputError, match="line 3") as err:
        src.estimates(ds.frame(0))
    assert err.value.path.endswith("000000.csv")
    (d / "000000.csv").write_text("class_id,qw,qx,qy,qz,tx,ty,tz\n1,0,0,0,0,0,0,0\n")
    assert src.estimates(ds.frame(0))[1] is None  # all-zero row = failure
    (d / "000000.csv").write_text("cls,w,x,y,z\n")
    with pytest.raises(InputError, match="header"):
        src.estimates(ds.frame(0))


def test_gt_source_is_the_ground_truth(ds):
    f = ds.frame(0)
    est = load_init("gt", ds).estimates(f)
    for o in f.objects:
        np.testing.assert_array_equal(est[o.class_id], o.T_cam_obj)


def test_perturbed_ranges_and_reproducibility(ds):
    src = load_init("perturbed:30,0.02,7", ds)
    assert (src.rot_deg, src.trans_m, src.seed) == (30.0, 0.02, 7)
    frames = [ds.frame(i) for i in range(len(ds))]
    forward = [src.estimates(f) for f in frames]
    backward = [load_init("perturbed:30,0.02,7", ds).estimates(f) for f in reversed(frames)][::-1]
    other_seed = load_init("perturbed:30,0.02,8", ds).estimates(frames[0])
    for f, a, b in zip(frames, forward, backward):
        for o in f.objects:
            np.testing.assert_array_equal(a[o.class_id], b[o.class_id])  # order-independent
            angle = np.degrees(rotation_angle_rad(a[o.class_id][:3, :3], o.T_cam_obj[:3, :3]))
            dt = a[o.class_id][:3, 3] - o.T_cam_obj[:3, 3]
            assert 0 < angle <= 30 + 1e-9 and np.abs(dt).max() <= 0.02
    assert not np.allclose(other_seed[1], forward[0][1])
    default = load_init("perturbed", ds)
    assert (default.rot_deg, default.trans_m, default.seed) == (45.0, 0.05, 0)
    assert json.dumps(default.describe())


@pytest.mark.parametrize(
    "spec, message",
    [
        ("nonsense", "unknown initialization kind"),
        ("simple", "needs a path"),
        ("perturbed:a,b", "must be numbers"),
        ("perturbed:1,2,3,4", "perturbed"),
        ("perturbed:200,0.1", "ROT_DEG"),
        ("perturbed:10,inf", "finite TRANS_M"),
        ("perturbed:10,nan", "finite TRANS_M"),
        ("perturbed:nan,0.1", "ROT_DEG"),
        ("gt:x", "no argument"),
    ],
)
def test_bad_specs(ds, spec, message):
    with pytest.raises(InputError, match=message):
        load_init(spec, ds)


def test_simple_on_shared_posecnn_icp_first_keyframe(ycbv_root, shared_dir):
    ds = YCBVideo(ycbv_root)
    d = shared_dir / "ycbv_public/akeaveny_densefusion/tools/YCB/matlab/results/posecnn"
    est = load_init(f"simple:{d}", ds).estimates(ds.frame(0))
    assert sorted(est) == [1, 6, 14, 19, 20]
    raw = scipy.io.loadmat(str(d / "0000.mat"))
    for c, row in zip(raw["class_ids"].reshape(-1), raw["poses"]):
        np.testing.assert_allclose(est[int(c)][:3, :3], quat_to_rot(row[:4]), atol=1e-12)
        np.testing.assert_allclose(est[int(c)][:3, 3], row[4:], atol=1e-15)
    master_chef = ds.frame(0).objects[0]
    assert np.linalg.norm(est[1][:3, 3] - master_chef.T_cam_obj[:3, 3]) < 0.01  # ICP is within 1 cm here


def test_bop_csv_of_another_dataset_is_refused_even_with_missing_miss(ds, tmp_path):
    """A synthetic BOP CSV (scene 9048) against this dataset's keys (scenes 48/49) matches nothing: refused."""
    path = write_bop_csv([BOPRow(9048, 1, 3, 1.0, _pose(0.3, [0, 0, 0.8]))], tmp_path / "synth.csv", ds)
    for spec in (f"bop:{path}", f"bop:{path},missing=miss"):
        with pytest.raises(InputError, match="none of its 1 images matches a keyframe") as err:
            load_init(spec, ds)
        assert err.value.path == str(path) and err.value.field == "scene_id/im_id"
    write_bop_csv(
        [BOPRow(9048, 1, 3, 1.0, _pose(0.3, [0, 0, 0.8])), BOPRow(49, 3, 1, 1.0, _pose(0.1, [0, 0, 1]))], path, ds
    )
    assert load_init(f"bop:{path},missing=miss", ds).estimates(ds.frame(2))[1] is not None  # one match is enough


def test_result_folder_of_another_dataset_is_refused(ds, tmp_path):
    d = tmp_path / "simple"
    d.mkdir()
    scipy.io.savemat(str(d / "0042.mat"), {"class_ids": np.array([[1]]), "poses": _row(_pose(0.1, [0, 0, 0.7]))[None]})
    with pytest.raises(InputError, match="none of its 1 result files .*0042.mat") as err:
        load_init(f"simple:{d},missing=miss", ds)
    assert err.value.path == str(d)
