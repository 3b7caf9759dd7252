"""The generated G1 model: mass, joints, limits, gains, MJCF/URDF agreement."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from ulc_teleop.robots.g1 import description as d
from ulc_teleop.robots.g1.export import export_model
from ulc_teleop.robots.g1.joints import DAMPED_ARM_JOINTS, G1_JOINTS
from ulc_teleop.robots.g1.mjcf import HEAD_CAMERAS, build_model, head_camera_fovy
from ulc_teleop.robots.g1.urdf import build_urdf

FK_FRAMES = ("left_palm", "right_palm", "left_ankle_sole_ref", "right_ankle_sole_ref", "d435_head_camera")


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return build_model("full")


def test_total_mass_matches_published_figure(model):
    assert sum(model.body_mass) == pytest.approx(33.34, rel=0.005)


def test_29_actuated_joints_in_dds_motor_order(model, published_facts):
    published = [j["name"] for j in published_facts["joints_in_dds_motor_order"]]
    assert list(G1_JOINTS.names) == published
    assert model.nu == 29
    assert [model.actuator(i).name for i in range(model.nu)] == published
    assert [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, model.actuator_trnid[i, 0]) for i in range(model.nu)] == published


def test_joint_ranges_limits_and_gains_match_published(model, published_facts):
    for i, joint in enumerate(published_facts["joints_in_dds_motor_order"]):
        mj = model.joint(joint["name"])
        np.testing.assert_allclose(mj.range, joint["range"], atol=1e-9)
        assert mj.armature[0] == pytest.approx(joint["armature"], rel=1e-6)
        assert G1_JOINTS.kp[i] == pytest.approx(joint["kp"], rel=1e-5)
        if i in DAMPED_ARM_JOINTS:  # damped for the link, not the rotor
            assert G1_JOINTS.kd[i] == d.ARM_DAMPING > joint["kd"]
        else:
            assert G1_JOINTS.kd[i] == pytest.approx(joint["kd"], rel=1e-5)
        assert G1_JOINTS.effort[i] == joint["effort_limit"]
        assert G1_JOINTS.velocity[i] == joint["velocity_limit"]
        np.testing.assert_allclose(model.actuator_forcerange[i], [-joint["effort_limit"], joint["effort_limit"]])


def test_actuator_applies_lowcmd_pd_law(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("default").id)
    data.qvel[6:] = 0.3
    i = 3  # knee
    q_des, dq_des, tau_ff = 0.9, 0.1, 2.0
    data.ctrl[i] = G1_JOINTS.kp[i] * q_des + G1_JOINTS.kd[i] * dq_des + tau_ff
    mujoco.mj_forward(model, data)
    joint = model.joint(G1_JOINTS.names[i])
    expected = G1_JOINTS.kp[i] * (q_des - data.qpos[joint.qposadr[0]]) + G1_JOINTS.kd[i] * (dq_des - data.qvel[joint.dofadr[0]]) + tau_ff
    assert data.actuator_force[i] == pytest.approx(np.clip(expected, -G1_JOINTS.effort[i], G1_JOINTS.effort[i]))


def test_training_profile_collides_feet_with_floor_only():
    model = build_model("training")
    colliding = [i for i in range(model.ngeom) if model.geom_contype[i] or model.geom_conaffinity[i]]
    bodies = {model.body(model.geom_bodyid[i]).name for i in colliding}
    assert bodies == {"world", *d.FOOT_BODIES}
    assert sum(1 for i in colliding if model.geom_bodyid[i] != 0) == 8


def test_full_profile_arms_and_hands_collide_with_scene():
    model = build_model("full", "tabletop")
    bodies = {model.body(model.geom_bodyid[i]).name for i in range(model.ngeom) if model.geom_contype[i] & 2}
    assert {"left_wrist_yaw_link", "right_elbow_link", "torso_link", "left_knee_link"} <= bodies


def test_standing_pose_pelvis_height_puts_soles_on_the_floor(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("default").id)
    mujoco.mj_forward(model, data)
    assert data.qpos[2] == pytest.approx(d.DEFAULT_PELVIS_HEIGHT)
    for foot in d.FOOT_BODIES:
        spheres = [i for i in range(model.ngeom) if model.geom_bodyid[i] == model.body(foot).id and model.geom_contype[i]]
        lowest = min(data.geom_xpos[i, 2] - model.geom_size[i, 0] for i in spheres)
        assert abs(lowest) < 0.01


def test_sensors_and_cameras_exist(model):
    for name in ("pelvis_quat", "pelvis_gyro", "pelvis_accel", "torso_quat", "torso_gyro", "torso_accel"):
        model.sensor(name)
    left, right = (model.camera(name) for name in HEAD_CAMERAS)
    assert np.linalg.norm(left.pos - right.pos) == pytest.approx(d.STEREO_BASELINE)
    assert model.cam_fovy[left.id] == pytest.approx(head_camera_fovy())
    hfov = 2 * np.degrees(np.arctan(np.tan(np.radians(model.cam_fovy[left.id]) / 2) * 640 / 480))
    assert hfov == pytest.approx(90.0)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("default").id)
    mujoco.mj_forward(model, data)
    optical_axis = -data.cam_xmat[left.id].reshape(3, 3)[:, 2]
    assert optical_axis[0] > 0.5 and optical_axis[2] < -0.5  # forward and down


def test_mjcf_and_urdf_forward_kinematics_agree(tmp_path, model):
    urdf = tmp_path / "g1.urdf"
    urdf.write_text(build_urdf())
    pmodel = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
    pdata = pmodel.createData()
    mdata = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    mj_qpos = {n: model.joint(n).qposadr[0] for n in G1_JOINTS.names}
    worst = 0.0
    for _ in range(100):
        joints = rng.uniform(G1_JOINTS.lower, G1_JOINTS.upper)
        base = np.concatenate([rng.normal(size=3) * 0.3, _random_quat(rng)])
        mdata.qpos[:7] = base
        for name, value in zip(G1_JOINTS.names, joints):
            mdata.qpos[mj_qpos[name]] = value
        mujoco.mj_kinematics(model, mdata)
        q = np.zeros(pmodel.nq)
        q[:3], q[3:7] = base[:3], np.roll(base[3:7], -1)  # pinocchio: x, y, z, w
        for name, value in zip(G1_JOINTS.names, joints):
            q[pmodel.joints[pmodel.getJointId(name)].idx_q] = value
        pin.framesForwardKinematics(pmodel, pdata, q)
        for frame in FK_FRAMES:
            p_pin = pdata.oMf[pmodel.getFrameId(frame)].translation
            worst = max(worst, np.linalg.norm(p_pin - mdata.site_xpos[model.site(frame).id]))
    assert worst < 1e-3


def _random_quat(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def test_export_writes_loadable_mjcf_and_urdf(tmp_path):
    import placo

    mjcf, urdf = export_model(tmp_path)
    reloaded = mujoco.MjModel.from_xml_path(str(mjcf))
    assert reloaded.nu == 29 and sum(reloaded.body_mass) == pytest.approx(33.341, rel=1e-4)
    robot = placo.RobotWrapper(str(urdf), placo.Flags.ignore_collisions)
    assert set(G1_JOINTS.names) <= set(robot.joint_names())
