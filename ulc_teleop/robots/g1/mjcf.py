"""Generate the G1 MuJoCo model from the description, through ``mujoco.MjSpec``.

Actuators reproduce the Unitree motor driver's law exactly, inside MuJoCo's
step: force = ctrl − kp·q − kd·q̇ with ctrl = kp·q* + kd·q̇* + τ_ff, clipped to
the motor's effort limit.  The backend writes per-command kp/kd into
``actuator_biasprm`` only when they change, so PD runs every physics step in C
(and the kd term is integrated implicitly by ``implicitfast``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from ulc_teleop.robots.g1 import description as d
from ulc_teleop.robots.g1.geometry import SHAPES, Shape
from ulc_teleop.robots.g1.joints import G1_JOINTS

PHYSICS_DT = 0.005
FLOATING_BASE = "floating_base"
HEAD_CAMERAS = ("head_left", "head_right")
THIRD_PERSON_CAMERA = "third_person"

# Contact bits: the world (floor, scene objects) and the robot.  Robot geoms
# collide with the world but never with each other (no self-collision).
WORLD_BIT, ROBOT_BIT = 1, 2
COLLISION_PROFILES = ("training", "full")

_GEOM_TYPES = {
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "box": mujoco.mjtGeom.mjGEOM_BOX,
}
VISUAL_GROUP, COLLISION_GROUP = 2, 3


def quat_from_rpy(rpy) -> np.ndarray:
    """Fixed-axis roll-pitch-yaw (URDF convention) to a (w, x, y, z) quaternion."""
    quat = np.zeros(4)
    mat = _rot_z(rpy[2]) @ _rot_y(rpy[1]) @ _rot_x(rpy[0])
    mujoco.mju_mat2Quat(quat, mat.ravel())
    return quat


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def head_camera_poses() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Stereo camera (pos, quat) in the torso frame, MuJoCo camera convention.

    The mount's x axis is the optical axis; a MuJoCo camera looks along its
    −z with +y up, so the camera frame is the mount rotated by x_c = −y_m,
    y_c = z_m, z_c = −x_m.  The eyes sit ±baseline/2 along the mount's y.
    """
    site = d.SITES["d435_head_camera"]
    mount = _rot_y(site.rpy[1])
    optical = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # columns: x_c, y_c, z_c in mount frame
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (mount @ optical).ravel())
    poses = {}
    for name, side in zip(HEAD_CAMERAS, (1.0, -1.0)):
        pos = np.asarray(site.pos) + mount @ np.array([0.0, side * d.STEREO_BASELINE / 2, 0.0])
        poses[name] = (pos, quat.copy())
    return poses


def head_camera_fovy(width: int = 640, height: int = 480) -> float:
    """Vertical field of view (deg) giving the stereo pair's horizontal FOV."""
    half_h = np.tan(np.radians(d.STEREO_HFOV_DEG) / 2)
    return float(np.degrees(2 * np.arctan(half_h * height / width)))


def build_spec(collision: str = "full", floor: bool = True) -> mujoco.MjSpec:
    """The G1 on a floor, with the chosen collision profile."""
    if collision not in COLLISION_PROFILES:
        raise ValueError(f"collision profile must be one of {COLLISION_PROFILES}, got {collision!r}")
    spec = mujoco.MjSpec()
    spec.modelname = "g1_29dof"
    _set_options(spec)
    if floor:
        spec.worldbody.add_geom(
            name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], rgba=[0.45, 0.5, 0.55, 1],
            contype=WORLD_BIT, conaffinity=ROBOT_BIT | WORLD_BIT, friction=[d.FOOT_FRICTION, 0.005, 0.0001],
        )
    spec.worldbody.add_light(name="sun", pos=[0, 0, 4], dir=[0, 0, -1], castshadow=False, type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    bodies = {"world": spec.worldbody}
    for link in d.LINKS:
        body = bodies[link.parent or "world"].add_body(
            name=link.name, pos=link.pos, quat=link.quat, mass=link.inertial.mass,
            ipos=link.inertial.com, iquat=link.inertial.quat, inertia=link.inertial.diag,
        )
        bodies[link.name] = body
        if link.joint is None:
            body.add_freejoint(name=FLOATING_BASE)
        else:
            motor = d.MOTORS[dict(d.DDS_JOINTS)[link.joint.name]]
            body.add_joint(name=link.joint.name, axis=link.joint.axis, range=link.joint.limits,
                           limited=mujoco.mjtLimited.mjLIMITED_TRUE, armature=motor.armature)
    for shape in SHAPES:
        _add_shape(bodies[shape.body], shape, collision)
    for name, site in d.SITES.items():
        bodies[site.body].add_site(name=name, pos=site.pos, quat=quat_from_rpy(site.rpy), size=[0.01, 0, 0], group=4)
    _add_actuators(spec)
    _add_sensors(spec)
    _add_cameras(spec, bodies["torso_link"])
    _add_keyframes(spec)
    return spec


def build_model(collision: str = "full", scene: str = "flat") -> mujoco.MjModel:
    from ulc_teleop.robots.scenes import add_scene

    spec = build_spec(collision)
    add_scene(spec, scene)
    return spec.compile()


def _set_options(spec: mujoco.MjSpec) -> None:
    spec.option.timestep = PHYSICS_DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.iterations = 10
    spec.option.ls_iterations = 20
    spec.compiler.degree = False
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.visual.quality.shadowsize = 0


def _add_shape(body, shape: Shape, collision: str) -> None:
    kind = _GEOM_TYPES[shape.kind]
    size = list(shape.size) + [0.0] * (3 - len(shape.size))
    if shape.visual:
        body.add_geom(type=kind, size=size, pos=shape.pos, quat=shape.quat, rgba=shape.rgba,
                      contype=0, conaffinity=0, group=VISUAL_GROUP, mass=0, density=0)
    collides = shape.collision == "foot" or (shape.collision == "body" and collision == "full")
    if collides:
        body.add_geom(type=kind, size=size, pos=shape.pos, quat=shape.quat, rgba=(0.8, 0.3, 0.2, 0.5),
                      contype=ROBOT_BIT, conaffinity=WORLD_BIT, group=COLLISION_GROUP, mass=0, density=0,
                      friction=[d.FOOT_FRICTION, 0.005, 0.0001], condim=3,
                      name=f"{shape.body}_foot{_foot_index(body)}" if shape.collision == "foot" else "")


def _foot_index(body) -> int:
    return sum(1 for g in body.geoms if g.name.startswith(f"{body.name}_foot"))


def _add_actuators(spec: mujoco.MjSpec) -> None:
    for i, name in enumerate(G1_JOINTS.names):
        spec.add_actuator(
            name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gaintype=mujoco.mjtGain.mjGAIN_FIXED, gainprm=[1.0] + [0.0] * 9,
            biastype=mujoco.mjtBias.mjBIAS_AFFINE, biasprm=[0.0, -G1_JOINTS.kp[i], -G1_JOINTS.kd[i]] + [0.0] * 7,
            forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE, forcerange=[-G1_JOINTS.effort[i], G1_JOINTS.effort[i]],
            ctrllimited=mujoco.mjtLimited.mjLIMITED_FALSE,
        )


def _add_sensors(spec: mujoco.MjSpec) -> None:
    site = mujoco.mjtObj.mjOBJ_SITE
    for prefix, site_name in (("pelvis", "imu_in_pelvis"), ("torso", "imu_in_torso")):
        spec.add_sensor(name=f"{prefix}_quat", type=mujoco.mjtSensor.mjSENS_FRAMEQUAT, objtype=site, objname=site_name)
        spec.add_sensor(name=f"{prefix}_gyro", type=mujoco.mjtSensor.mjSENS_GYRO, objtype=site, objname=site_name)
        spec.add_sensor(name=f"{prefix}_accel", type=mujoco.mjtSensor.mjSENS_ACCELEROMETER, objtype=site, objname=site_name)


def _add_cameras(spec: mujoco.MjSpec, torso) -> None:
    fovy = head_camera_fovy()
    for name, (pos, quat) in head_camera_poses().items():
        torso.add_camera(name=name, pos=pos, quat=quat, fovy=fovy)
    spec.worldbody.add_camera(
        name=THIRD_PERSON_CAMERA, mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM,
        pos=[1.8, -1.8, 1.5], quat=_look_at_quat(np.array([1.8, -1.8, 1.5]), np.array([0.0, 0.0, 0.7])), fovy=50,
    )


def _look_at_quat(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([right, up, back]).ravel())
    return quat


def _add_keyframes(spec: mujoco.MjSpec) -> None:
    for name, height, joints in (
        ("default", d.DEFAULT_PELVIS_HEIGHT, G1_JOINTS.default),
        ("zero", d.ZERO_POSE_PELVIS_HEIGHT, np.zeros(G1_JOINTS.count)),
    ):
        qpos = np.concatenate([[0.0, 0.0, height, 1.0, 0.0, 0.0, 0.0], _dds_to_qpos_order(joints)])
        spec.add_key(name=name, qpos=qpos, ctrl=G1_JOINTS.kp * joints)


def _dds_to_qpos_order(values) -> np.ndarray:
    """Reorder a DDS-ordered joint vector into the MJCF's kinematic-tree order."""
    tree_order = [link.joint.name for link in d.LINKS if link.joint is not None]
    return np.asarray(values)[G1_JOINTS.indices(tree_order)]
