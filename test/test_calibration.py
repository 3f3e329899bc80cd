"""Calibration maths (ROS-free): the YAML round trip, joint interpolation, and the AX = XB hand-eye
solver on synthetic stations with a known answer."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rvt_ros.control.ik import PandaIK
from rvt_ros.core import franka
from rvt_ros.core.transforms import invert, pose_matrix
from rvt_ros.perception.calibration import CameraExtrinsic, JointHistory, load_calibration, save_calibration, sim_calibration, solve_hand_eye, transform_distance, wrist_camera_pose


def random_pose(rng, t_scale=0.3, deg=60.0):
    return pose_matrix(rng.uniform(-t_scale, t_scale, 3), Rotation.from_rotvec(np.radians(deg) * rng.uniform(-1, 1, 3)).as_quat())


def test_calibration_yaml_round_trip(tmp_path):
    cams = sim_calibration()
    path = tmp_path / "calib.yaml"
    save_calibration(path, cams)
    back = load_calibration(path)
    assert set(back) == set(cams)
    assert back["front"].fixed and not back["wrist"].fixed and back["wrist"].parent == franka.HAND_FRAME
    for n in cams:
        dt, dr = transform_distance(cams[n].matrix, back[n].matrix)
        assert dt < 1e-8 and dr < 1e-5


@pytest.mark.parametrize("text, why", [
    ("cameras: {}", "non-empty"),
    ("cameras: {front: {parent: panda_link0, translation: [1, 2]}}", "3 numbers"),
    ("cameras: {front: {parent: world, translation: [1, 2, 3]}}", "parent"),
    ("cameras: {front: {translation: [1, 2, 3], rotation_xyzw: [0, 0, 0, 2]}}", "unit quaternion"),
])
def test_bad_calibration_files_say_why(tmp_path, text, why):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=why):
        load_calibration(path)


def test_joint_history_interpolates_at_the_image_stamp():
    h = JointHistory(keep_s=1.0, max_gap_s=0.05)
    for k in range(11):
        h.add(0.01 * k, np.full(7, 0.01 * k))
    assert np.allclose(h.at(0.043), 0.043)
    assert np.allclose(h.at(0.05), 0.05)  # an exact stamp
    assert h.at(0.2) is None  # newer than the newest: wait
    assert h.at(-0.1) is None
    h.add(0.3, np.zeros(7))  # a 0.2 s gap (dropout) is not interpolated
    assert h.at(0.2) is None


def test_wrist_pose_is_fk_times_mount():
    ik = PandaIK()
    mount = sim_calibration(["wrist"])["wrist"].matrix
    base_T_hand = ik.link_poses(franka.Q_READY)[franka.HAND_FRAME]
    T = wrist_camera_pose(base_T_hand, mount)
    # the camera sits beside the hand, looking down past the fingertips at the ready pose
    assert np.linalg.norm(T[:3, 3] - base_T_hand[:3, 3]) < 0.1
    assert T[2, 2] < -0.5


@pytest.mark.parametrize("mode", ["eye_in_hand", "eye_to_hand"])
def test_hand_eye_solver_recovers_a_known_transform(mode):
    rng = np.random.default_rng(0)
    X = random_pose(rng, 0.1, 90.0)  # the unknown: hand <- camera, or base <- camera
    Y = random_pose(rng, 0.5, 90.0)  # the other unknown: base <- target, or hand <- target
    H, C = [], []
    for _ in range(12):
        h = pose_matrix(rng.uniform([0.3, -0.3, 0.2], [0.7, 0.3, 0.6]), Rotation.from_rotvec(rng.uniform(-0.8, 0.8, 3)).as_quat())
        # eye in hand: base <- target = h X c; eye to hand: X c = h Y
        c = invert(X) @ invert(h) @ Y if mode == "eye_in_hand" else invert(X) @ h @ Y
        noise = pose_matrix(rng.normal(0, 0.0005, 3), Rotation.from_rotvec(rng.normal(0, np.radians(0.05), 3)).as_quat())
        H.append(h), C.append(c @ noise)
    est = solve_hand_eye(H, C, mode)
    dt, dr = transform_distance(est, X)
    assert dt < 0.005 and dr < 0.3, (dt, dr)


def test_hand_eye_solver_refuses_degenerate_motions():
    X = pose_matrix([0.05, 0, 0.02], [0, 0, 0, 1])
    H = [pose_matrix([0.5, 0, 0.4], Rotation.from_euler("z", a, degrees=True).as_quat()) for a in (0, 20, 40, 60)]
    C = [invert(X) @ invert(h) for h in H]
    with pytest.raises(ValueError, match="one axis"):
        solve_hand_eye(H, C, "eye_in_hand")
    with pytest.raises(ValueError, match="mode"):
        solve_hand_eye(H, C, "sideways")


def test_extrinsic_rejects_a_non_rotation():
    with pytest.raises(ValueError, match="rotation"):
        CameraExtrinsic("front", "panda_link0", np.diag([1.0, 1.0, -1.0, 1.0]))


def test_calibration_command_solves_stations_from_joints_and_updates_the_file(tmp_path, capsys):
    import yaml

    from rvt_ros.core.transforms import matrix_pose
    from rvt_ros.perception.calibration import main

    rng = np.random.default_rng(1)
    ik = PandaIK()
    mount = sim_calibration(["wrist"])["wrist"].matrix  # the unknown hand <- optical
    base_T_target = pose_matrix([0.55, 0.05, 0.0], Rotation.from_euler("z", 20, degrees=True).as_quat())
    stations = []
    for _ in range(10):
        q = franka.Q_READY + rng.uniform(-0.35, 0.35, 7)
        c = invert(ik.link_poses(q)[franka.HAND_FRAME] @ mount) @ base_T_target
        t, quat = matrix_pose(c)
        stations.append({"joints": q.tolist(), "camera_T_target": {"translation": t.tolist(), "rotation_xyzw": quat.tolist()}})
    path = tmp_path / "stations.yaml"
    path.write_text(yaml.safe_dump({"stations": stations}))
    out = tmp_path / "calib.yaml"
    save_calibration(out, sim_calibration(["front"]))  # an existing file keeps its other cameras
    assert main([str(path), "--camera", "wrist", "--mode", "eye_in_hand", "--out", str(out)]) == 0
    assert "target consistency" in capsys.readouterr().out
    cams = load_calibration(out)
    assert set(cams) == {"front", "wrist"} and cams["wrist"].parent == franka.HAND_FRAME
    dt, dr = transform_distance(cams["wrist"].matrix, mount)
    assert dt < 1e-4 and dr < 0.01
    (tmp_path / "bad.yaml").write_text("stations: [{joints: [0, 0]}]")
    assert main([str(tmp_path / "bad.yaml"), "--camera", "w", "--mode", "eye_in_hand", "--out", str(out)]) == 1
