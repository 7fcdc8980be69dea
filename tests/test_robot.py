"""The UR3 model: MuJoCo kinematics against DH, the committed MJCF, limits, rendering, playback."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from mdlt.project import ProjectConfig
from mdlt.robot import JOINT_NAMES, RobotConfig, Ur3, dh_forward
from mdlt.robot.mjcf import build_mjcf
from mdlt.robot.ur3 import DH_A, DH_D, UR3_XML

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def robot():
    with Ur3() as ur3:
        yield ur3


def test_mujoco_kinematics_equal_the_dh_product(robot: Ur3) -> None:
    q = np.random.default_rng(0).uniform(-2 * np.pi, 2 * np.pi, (1000, 6))
    assert np.abs(robot.link_frames(q) - dh_forward(q)).max() < 1e-9


def test_dh_gives_the_ur3_home_pose_by_hand() -> None:
    # UR's home pose (0, -90°, 0, -90°, 0, 0): upper arm, forearm and wrist link straight up;
    # the elbow-to-wrist offset d4 and the flange d6 stick out sideways, along -y0.
    flange = dh_forward(np.array([[0, -np.pi / 2, 0, -np.pi / 2, 0, 0]]))[0, 5, :3, 3]
    assert flange == pytest.approx([0, -(DH_D[3] + DH_D[5]), DH_D[0] - DH_A[1] - DH_A[2] + DH_D[4]], abs=1e-12)
    # All zeros: the arm stretched out along -x0 at shoulder height, the wrist link pointing down.
    flange = dh_forward(np.zeros((1, 6)))[0, 5, :3, 3]
    assert flange == pytest.approx([DH_A[1] + DH_A[2], -(DH_D[3] + DH_D[5]), DH_D[0] - DH_D[4]], abs=1e-12)


def test_committed_mjcf_is_the_generated_one() -> None:
    # Regenerate with: python -c 'from mdlt.robot.mjcf import write_mjcf; write_mjcf()'
    assert UR3_XML.read_text() == build_mjcf(RobotConfig())


def test_config_checks_its_values() -> None:
    with pytest.raises(ValueError, match=r"robot: unknown key\(s\) speed"):
        ProjectConfig.from_params({"robot": {"speed": 1}})
    with pytest.raises(ValueError, match="velocity_limits_deg_s must be 6 positive numbers"):
        RobotConfig(velocity_limits_deg_s=(180, 180, 180))


def test_model_has_the_spec_joints_limits_actuators_and_camera(robot: Ur3) -> None:
    model = robot.model
    assert [model.joint(i).name for i in range(model.njnt)] == list(JOINT_NAMES)
    expected = np.array([2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi])
    assert np.allclose(model.jnt_range, np.stack([-expected, expected], 1))
    assert np.allclose(RobotConfig().velocity_limits, np.radians([180, 180, 180, 360, 360, 360]))
    assert model.nu == 6 and np.all(model.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE)
    assert np.allclose(model.actuator_gainprm[:, 0], -model.actuator_biasprm[:, 1])  # position servos
    assert [model.joint(j).name for j in model.actuator_trnid[:, 0]] == list(JOINT_NAMES)
    assert model.ncam == 1 and model.camera(0).name == "front"


def test_params_limits_reach_the_loaded_model() -> None:
    config = RobotConfig(position_limits_deg=(170, 170, 150, 170, 170, 170))
    with Ur3(config) as ur3:
        assert np.degrees(ur3.model.jnt_range[2]) == pytest.approx([-150, 150])
        assert np.degrees(ur3.model.actuator_ctrlrange[0]) == pytest.approx([-170, 170])


def test_arm_angles_are_completed_with_the_fixed_wrists() -> None:
    with Ur3(RobotConfig(wrist_2=0.3, wrist_3=-0.2)) as ur3:
        full = ur3.configurations(np.array([[0.1, 0.2, 0.3, 0.4]]))
        assert full.tolist() == [[0.1, 0.2, 0.3, 0.4, 0.3, -0.2]]
        with pytest.raises(ValueError, match=r"\(N, 4\) or \(N, 6\)"):
            ur3.configurations(np.zeros((2, 5)))


def test_render_shows_the_arm_where_it_points(robot: Ur3) -> None:
    # The camera faces the dancer: the arm stretched to the dancer's right (q = 0) appears on the
    # left of the picture, stretched to the left (q1 = 180°) on the right.
    images = robot.render(np.array([[0, 0, 0, -np.pi / 2], [np.pi, 0, 0, -np.pi / 2]]))
    assert images.shape == (2, 480, 480, 3) and images.dtype == np.uint8
    background = images[0, 0, 0].astype(int)
    robot_pixels = np.abs(images.astype(int) - background).sum(axis=-1) > 60
    left, right = robot_pixels[..., :200].sum(axis=(1, 2)), robot_pixels[..., 280:].sum(axis=(1, 2))
    assert left[0] > 5 * right[0] and right[1] > 5 * left[1]


def test_render_draws_segments(robot: Ur3) -> None:
    q = np.array([[0, -np.pi / 2, 0, -np.pi / 2]])  # straight up, clear of the segment
    segment = [np.array([[[0.0, 0.0, 0.15], [-0.4, 0.0, -0.3]]])]
    plain, marked = robot.render(q)[0].astype(int), robot.render(q, segments=segment)[0].astype(int)
    red = (marked[..., 0] > 150) & (marked[..., 1] < 80) & (marked[..., 2] < 80)
    assert red.sum() > 300 and not ((plain[..., 0] > 150) & (plain[..., 1] < 80) & (plain[..., 2] < 80)).any()


def test_play_tracks_a_smooth_trajectory_through_the_actuators(robot: Ur3) -> None:
    t = np.arange(600) / 60.0
    q = np.stack(
        [
            0.5 * np.sin(np.pi * t),
            0.3 * np.sin(0.8 * np.pi * t),
            -0.8 + 0.4 * np.sin(1.2 * np.pi * t),
            -1.57 + 0.2 * np.sin(2 * np.pi * t),
        ],
        axis=1,
    )
    tracked = robot.play(q, fps=60.0)
    error = tracked - robot.configurations(q)
    assert tracked.shape == (600, 6) and np.array_equal(tracked[0], robot.configurations(q)[0])
    assert np.degrees(np.sqrt(np.mean(error**2, axis=0))).max() < 2.0
    # a held pose stays put: gravity is compensated, as by the UR controller
    still = robot.play(np.repeat(q[:1], 120, axis=0), fps=60.0)
    assert np.abs(still - still[0]).max() < 1e-3
    # far faster than the servo can follow: the tracking error shows it
    jumpy = robot.play(np.where((np.arange(60) // 3 % 2)[:, None] == 0, 0.0, 1.0) * np.ones((60, 4)), fps=60.0)
    assert np.abs(jumpy[:, :4] - np.where((np.arange(60) // 3 % 2)[:, None] == 0, 0.0, 1.0)).max() > 0.3
