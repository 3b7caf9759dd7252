"""The project's description of the Unitree G1 29-DoF (hardware rev 1.0).

This module is the single source of truth for the robot: the kinematic tree with
its inertials, the motors behind every joint (from which armature, PD gains and
limits are derived), the sensor mounts, foot contacts, standing poses and the
Unitree DDS motor order.  The MJCF (``mjcf.py``) and the URDF (``urdf.py``) are
both generated from it, so the simulator, the IK and the real robot can never
disagree about a number.

The figures are the published ones for the G1 rev 1.0 (Unitree's own model
files and the rotor inertias/gear ratios published with mjlab); units are SI,
quaternions are (w, x, y, z) and every pose is relative to the parent body.
The collision and visual shapes are the project's own: primitives only, so no
mesh files are needed anywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class Inertial:
    mass: float
    com: Vec3
    quat: Quat
    diag: Vec3


@dataclass(frozen=True)
class Joint:
    name: str
    axis: Vec3
    limits: tuple[float, float]


@dataclass(frozen=True)
class Link:
    name: str
    parent: str | None
    pos: Vec3
    quat: Quat
    inertial: Inertial
    joint: Joint | None = None


# Kinematic tree, parents before children.
LINKS: tuple[Link, ...] = (
    Link('pelvis', None, pos=(0.0, 0.0, 0.793), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(3.813, com=(0.0, 0.0, -0.07605), quat=(1.0, 0.0, -0.000399148, 0.0), diag=(0.010549, 0.0093089, 0.0079184))),
    Link('left_hip_pitch_link', 'pelvis', pos=(0.0, 0.064452, -0.1027), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(1.35, com=(0.002741, 0.047791, -0.02606), quat=(0.954862, 0.293964, 0.0302556, 0.030122), diag=(0.00181517, 0.00153422, 0.00116212)),
         joint=Joint('left_hip_pitch_joint', axis=(0.0, 1.0, 0.0), limits=(-2.5307, 2.8798))),
    Link('left_hip_roll_link', 'left_hip_pitch_link', pos=(0.0, 0.052, -0.030465), quat=(0.996179, 0.0, -0.0873386, 0.0),
         inertial=Inertial(1.52, com=(0.029812, -0.001045, -0.087934), quat=(0.977808, -1.97119e-05, 0.205576, -0.0403793), diag=(0.00254986, 0.00241169, 0.00148755)),
         joint=Joint('left_hip_roll_joint', axis=(1.0, 0.0, 0.0), limits=(-0.5236, 2.9671))),
    Link('left_hip_yaw_link', 'left_hip_roll_link', pos=(0.025001, 0.0, -0.12412), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(1.702, com=(-0.057709, -0.010981, -0.15078), quat=(0.600598, 0.15832, 0.223482, 0.751181), diag=(0.00776166, 0.00717575, 0.00160139)),
         joint=Joint('left_hip_yaw_joint', axis=(0.0, 0.0, 1.0), limits=(-2.7576, 2.7576))),
    Link('left_knee_link', 'left_hip_yaw_link', pos=(-0.078273, 0.0021489, -0.17734), quat=(0.996179, 0.0, 0.0873386, 0.0),
         inertial=Inertial(1.932, com=(0.005457, 0.003964, -0.12074), quat=(0.923418, -0.0327699, 0.0158246, 0.382067), diag=(0.0113804, 0.0112778, 0.00146458)),
         joint=Joint('left_knee_joint', axis=(0.0, 1.0, 0.0), limits=(-0.087267, 2.8798))),
    Link('left_ankle_pitch_link', 'left_knee_link', pos=(0.0, -9.4445e-05, -0.30001), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.074, com=(-0.007269, 0.0, 0.011137), quat=(0.603053, 0.369225, 0.369225, 0.603053), diag=(1.89e-05, 1.40805e-05, 6.9195e-06)),
         joint=Joint('left_ankle_pitch_joint', axis=(0.0, 1.0, 0.0), limits=(-0.87267, 0.5236))),
    Link('left_ankle_roll_link', 'left_ankle_pitch_link', pos=(0.0, 0.0, -0.017558), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.608, com=(0.026505, 0.0, -0.016425), quat=(-0.000481092, 0.728482, -0.000618967, 0.685065), diag=(0.00167218, 0.0016161, 0.000217621)),
         joint=Joint('left_ankle_roll_joint', axis=(1.0, 0.0, 0.0), limits=(-0.2618, 0.2618))),
    Link('right_hip_pitch_link', 'pelvis', pos=(0.0, -0.064452, -0.1027), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(1.35, com=(0.002741, -0.047791, -0.02606), quat=(0.954862, -0.293964, 0.0302556, -0.030122), diag=(0.00181517, 0.00153422, 0.00116212)),
         joint=Joint('right_hip_pitch_joint', axis=(0.0, 1.0, 0.0), limits=(-2.5307, 2.8798))),
    Link('right_hip_roll_link', 'right_hip_pitch_link', pos=(0.0, -0.052, -0.030465), quat=(0.996179, 0.0, -0.0873386, 0.0),
         inertial=Inertial(1.52, com=(0.029812, 0.001045, -0.087934), quat=(0.977808, 1.97119e-05, 0.205576, 0.0403793), diag=(0.00254986, 0.00241169, 0.00148755)),
         joint=Joint('right_hip_roll_joint', axis=(1.0, 0.0, 0.0), limits=(-2.9671, 0.5236))),
    Link('right_hip_yaw_link', 'right_hip_roll_link', pos=(0.025001, 0.0, -0.12412), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(1.702, com=(-0.057709, 0.010981, -0.15078), quat=(0.751181, 0.223482, 0.15832, 0.600598), diag=(0.00776166, 0.00717575, 0.00160139)),
         joint=Joint('right_hip_yaw_joint', axis=(0.0, 0.0, 1.0), limits=(-2.7576, 2.7576))),
    Link('right_knee_link', 'right_hip_yaw_link', pos=(-0.078273, -0.0021489, -0.17734), quat=(0.996179, 0.0, 0.0873386, 0.0),
         inertial=Inertial(1.932, com=(0.005457, -0.003964, -0.12074), quat=(0.923439, 0.0345276, 0.0116333, -0.382012), diag=(0.011374, 0.0112843, 0.00146452)),
         joint=Joint('right_knee_joint', axis=(0.0, 1.0, 0.0), limits=(-0.087267, 2.8798))),
    Link('right_ankle_pitch_link', 'right_knee_link', pos=(0.0, 9.4445e-05, -0.30001), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.074, com=(-0.007269, 0.0, 0.011137), quat=(0.603053, 0.369225, 0.369225, 0.603053), diag=(1.89e-05, 1.40805e-05, 6.9195e-06)),
         joint=Joint('right_ankle_pitch_joint', axis=(0.0, 1.0, 0.0), limits=(-0.87267, 0.5236))),
    Link('right_ankle_roll_link', 'right_ankle_pitch_link', pos=(0.0, 0.0, -0.017558), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.608, com=(0.026505, 0.0, -0.016425), quat=(0.000481092, 0.728482, 0.000618967, 0.685065), diag=(0.00167218, 0.0016161, 0.000217621)),
         joint=Joint('right_ankle_roll_joint', axis=(1.0, 0.0, 0.0), limits=(-0.2618, 0.2618))),
    Link('waist_yaw_link', 'pelvis', pos=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.214, com=(0.003494, 0.000233, 0.018034), quat=(0.289697, 0.591001, -0.337795, 0.672821), diag=(0.000163531, 0.000107714, 0.000102205)),
         joint=Joint('waist_yaw_joint', axis=(0.0, 0.0, 1.0), limits=(-2.618, 2.618))),
    Link('waist_roll_link', 'waist_yaw_link', pos=(-0.0039635, 0.0, 0.044), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.086, com=(0.0, 2.3e-05, 0.0), quat=(0.5, 0.5, -0.5, 0.5), diag=(8.245e-06, 7.079e-06, 6.339e-06)),
         joint=Joint('waist_roll_joint', axis=(1.0, 0.0, 0.0), limits=(-0.52, 0.52))),
    Link('torso_link', 'waist_roll_link', pos=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(7.818, com=(0.00203158, 0.000339683, 0.184568), quat=(0.999803, -6.03319e-05, 0.0198256, 0.00131986), diag=(0.121847, 0.109825, 0.0273735)),
         joint=Joint('waist_pitch_joint', axis=(0.0, 1.0, 0.0), limits=(-0.52, 0.52))),
    Link('left_shoulder_pitch_link', 'torso_link', pos=(0.0039563, 0.10022, 0.24778), quat=(0.990264, 0.139201, 1.38722e-05, -9.86868e-05),
         inertial=Inertial(0.718, com=(0.0, 0.035892, -0.011628), quat=(0.654152, 0.0130458, -0.326267, 0.68225), diag=(0.000465864, 0.000432842, 0.000406394)),
         joint=Joint('left_shoulder_pitch_joint', axis=(0.0, 1.0, 0.0), limits=(-3.0892, 2.6704))),
    Link('left_shoulder_roll_link', 'left_shoulder_pitch_link', pos=(0.0, 0.038, -0.013831), quat=(0.990268, -0.139172, 0.0, 0.0),
         inertial=Inertial(0.643, com=(-0.000227, 0.00727, -0.063243), quat=(0.701256, -0.0196223, -0.00710317, 0.712604), diag=(0.000691311, 0.000618011, 0.000388977)),
         joint=Joint('left_shoulder_roll_joint', axis=(1.0, 0.0, 0.0), limits=(-1.5882, 2.2515))),
    Link('left_shoulder_yaw_link', 'left_shoulder_roll_link', pos=(0.0, 0.00624, -0.1032), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.734, com=(0.010773, -0.002949, -0.072009), quat=(0.716879, -0.0964829, -0.0679942, 0.687134), diag=(0.00106187, 0.00103217, 0.000400661)),
         joint=Joint('left_shoulder_yaw_joint', axis=(0.0, 0.0, 1.0), limits=(-2.618, 2.618))),
    Link('left_elbow_link', 'left_shoulder_yaw_link', pos=(0.015783, 0.0, -0.080518), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.6, com=(0.064956, 0.004454, -0.010062), quat=(0.541765, 0.636132, 0.388821, 0.388129), diag=(0.000443035, 0.000421612, 0.000259353)),
         joint=Joint('left_elbow_joint', axis=(0.0, 1.0, 0.0), limits=(-1.0472, 2.0944))),
    Link('left_wrist_roll_link', 'left_elbow_link', pos=(0.1, 0.00188791, -0.01), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.085445, com=(0.0171394, 0.000537591, 4.8864e-07), quat=(0.575338, 0.411667, -0.574906, 0.411094), diag=(5.48211e-05, 4.96646e-05, 3.57798e-05)),
         joint=Joint('left_wrist_roll_joint', axis=(1.0, 0.0, 0.0), limits=(-1.97222, 1.97222))),
    Link('left_wrist_pitch_link', 'left_wrist_roll_link', pos=(0.038, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.48405, com=(0.0229999, -0.00111685, -0.00111658), quat=(0.249998, 0.661363, 0.293036, 0.643608), diag=(0.000430353, 0.000429873, 0.000164648)),
         joint=Joint('left_wrist_pitch_joint', axis=(0.0, 1.0, 0.0), limits=(-1.61443, 1.61443))),
    Link('left_wrist_yaw_link', 'left_wrist_pitch_link', pos=(0.046, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.254576, com=(0.0708244, 0.000191745, 0.00161742), quat=(0.510571, 0.526295, 0.468078, 0.493188), diag=(0.000646113, 0.000559993, 0.000147566)),
         joint=Joint('left_wrist_yaw_joint', axis=(0.0, 0.0, 1.0), limits=(-1.61443, 1.61443))),
    Link('right_shoulder_pitch_link', 'torso_link', pos=(0.0039563, -0.10021, 0.24778), quat=(0.990264, -0.139201, 1.38722e-05, 9.86868e-05),
         inertial=Inertial(0.718, com=(0.0, -0.035892, -0.011628), quat=(0.68225, -0.326267, 0.0130458, 0.654152), diag=(0.000465864, 0.000432842, 0.000406394)),
         joint=Joint('right_shoulder_pitch_joint', axis=(0.0, 1.0, 0.0), limits=(-3.0892, 2.6704))),
    Link('right_shoulder_roll_link', 'right_shoulder_pitch_link', pos=(0.0, -0.038, -0.013831), quat=(0.990268, 0.139172, 0.0, 0.0),
         inertial=Inertial(0.643, com=(-0.000227, -0.00727, -0.063243), quat=(0.712604, -0.00710317, -0.0196223, 0.701256), diag=(0.000691311, 0.000618011, 0.000388977)),
         joint=Joint('right_shoulder_roll_joint', axis=(1.0, 0.0, 0.0), limits=(-2.2515, 1.5882))),
    Link('right_shoulder_yaw_link', 'right_shoulder_roll_link', pos=(0.0, -0.00624, -0.1032), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.734, com=(0.010773, 0.002949, -0.072009), quat=(0.687134, -0.0679942, -0.0964829, 0.716879), diag=(0.00106187, 0.00103217, 0.000400661)),
         joint=Joint('right_shoulder_yaw_joint', axis=(0.0, 0.0, 1.0), limits=(-2.618, 2.618))),
    Link('right_elbow_link', 'right_shoulder_yaw_link', pos=(0.015783, 0.0, -0.080518), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.6, com=(0.064956, -0.004454, -0.010062), quat=(0.388129, 0.388821, 0.636132, 0.541765), diag=(0.000443035, 0.000421612, 0.000259353)),
         joint=Joint('right_elbow_joint', axis=(0.0, 1.0, 0.0), limits=(-1.0472, 2.0944))),
    Link('right_wrist_roll_link', 'right_elbow_link', pos=(0.1, -0.00188791, -0.01), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.085445, com=(0.0171394, -0.000537591, 4.8864e-07), quat=(0.411667, 0.575338, -0.411094, 0.574906), diag=(5.48211e-05, 4.96646e-05, 3.57798e-05)),
         joint=Joint('right_wrist_roll_joint', axis=(1.0, 0.0, 0.0), limits=(-1.97222, 1.97222))),
    Link('right_wrist_pitch_link', 'right_wrist_roll_link', pos=(0.038, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.48405, com=(0.0229999, 0.00111685, -0.00111658), quat=(0.643608, 0.293036, 0.661363, 0.249998), diag=(0.000430353, 0.000429873, 0.000164648)),
         joint=Joint('right_wrist_pitch_joint', axis=(0.0, 1.0, 0.0), limits=(-1.61443, 1.61443))),
    Link('right_wrist_yaw_link', 'right_wrist_pitch_link', pos=(0.046, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
         inertial=Inertial(0.254576, com=(0.0708244, -0.000191745, 0.00161742), quat=(0.493188, 0.468078, 0.526295, 0.510571), diag=(0.000646113, 0.000559993, 0.000147566)),
         joint=Joint('right_wrist_yaw_joint', axis=(0.0, 0.0, 1.0), limits=(-1.61443, 1.61443))),
)


@dataclass(frozen=True)
class Motor:
    """A Unitree actuator type.

    ``rotor_inertias`` and ``gears`` describe the two-stage planetary reduction;
    the reflected inertia (MuJoCo's ``armature``) is r1·(g2·g3)² + r2·g3² + r3.
    ``parallel`` is 2 for the joints driven through a 4-bar linkage by two
    motors (ankles, waist roll/pitch): their armature doubles.
    """

    effort: float
    velocity: float
    rotor_inertias: Vec3
    gears: Vec3
    parallel: int = 1

    @property
    def armature(self) -> float:
        (r1, r2, r3), (_, g2, g3) = self.rotor_inertias, self.gears
        return self.parallel * (r1 * (g2 * g3) ** 2 + r2 * g3**2 + r3)


_M5020 = dict(rotor_inertias=(1.39e-05, 1.7e-06, 1.69e-05), gears=(1.0, 3.5555555555555554, 4.5))
MOTORS: dict[str, Motor] = {
    "7520-14": Motor(88.0, 32.0, (4.89e-05, 9.8e-06, 5.33e-05), (1.0, 4.5, 3.1818181818181817)),
    "7520-22": Motor(139.0, 20.0, (4.89e-05, 1.09e-05, 7.38e-05), (1.0, 4.5, 5.0)),
    "5020": Motor(25.0, 37.0, **_M5020),
    "5020x2": Motor(50.0, 37.0, **_M5020, parallel=2),
    "4010": Motor(5.0, 22.0, (6.8e-06, 0.0, 0.0), (1.0, 5.0, 5.0)),
}

# The Unitree low-level (DDS) motor order: index i here is motor slot i of
# rt/lowcmd and rt/lowstate.  Every joint vector in the project uses it.
DDS_JOINTS: tuple[tuple[str, str], ...] = (
    ("left_hip_pitch_joint", "7520-14"),
    ("left_hip_roll_joint", "7520-22"),
    ("left_hip_yaw_joint", "7520-14"),
    ("left_knee_joint", "7520-22"),
    ("left_ankle_pitch_joint", "5020x2"),
    ("left_ankle_roll_joint", "5020x2"),
    ("right_hip_pitch_joint", "7520-14"),
    ("right_hip_roll_joint", "7520-22"),
    ("right_hip_yaw_joint", "7520-14"),
    ("right_knee_joint", "7520-22"),
    ("right_ankle_pitch_joint", "5020x2"),
    ("right_ankle_roll_joint", "5020x2"),
    ("waist_yaw_joint", "7520-14"),
    ("waist_roll_joint", "5020x2"),
    ("waist_pitch_joint", "5020x2"),
    ("left_shoulder_pitch_joint", "5020"),
    ("left_shoulder_roll_joint", "5020"),
    ("left_shoulder_yaw_joint", "5020"),
    ("left_elbow_joint", "5020"),
    ("left_wrist_roll_joint", "5020"),
    ("left_wrist_pitch_joint", "4010"),
    ("left_wrist_yaw_joint", "4010"),
    ("right_shoulder_pitch_joint", "5020"),
    ("right_shoulder_roll_joint", "5020"),
    ("right_shoulder_yaw_joint", "5020"),
    ("right_elbow_joint", "5020"),
    ("right_wrist_roll_joint", "5020"),
    ("right_wrist_pitch_joint", "4010"),
    ("right_wrist_yaw_joint", "4010"),
)

# PD gains follow from the armature: a 10 Hz natural frequency, damping ratio 2.
PD_NATURAL_FREQUENCY_HZ = 10.0
PD_DAMPING_RATIO = 2.0

# Except the damping of the shoulders and elbows, which the link sets, not the rotor (our
# choice).  The rule gives them kd 0.91 N·m·s/rad, but the arm's inertia about the shoulder
# pitch is 0.13 kg·m² (0.36 with 2 kg on the wrist), 37-100x the rotor's, so with kp 14.3
# N·m/rad the arm is a 1.0-1.6 Hz pendulum with damping ratio 0.20-0.33, rung by every step of
# a gait of about that frequency.  3.2 gives a damping ratio of 0.70 with 2 kg on the wrist and
# 1.16 without.  Run on the ULC run's 218.1 M checkpoint without retraining (training env, 128
# envs, 10 s): arm kernel 0.570 -> 0.614, velocity 0.765 -> 0.779 (kd 2.0: 0.619 / 0.764; 5.0:
# 0.582 / 0.783); docs/results.md, item 35.
ARM_DAMPING = 3.2
ARM_DAMPED_JOINTS = ("shoulder", "elbow")  # name fragments

# The policy's standing pose (knees bent), DDS order, and the pelvis height it
# stands at on flat ground.
DEFAULT_POSE_DDS: tuple[float, ...] = (
    -0.312, 0.0, 0.0, 0.669, -0.363, 0.0,
    -0.312, 0.0, 0.0, 0.669, -0.363, 0.0,
    0.0, 0.0, 0.0,
    0.2, 0.2, 0.0, 0.6, 0.0, 0.0, 0.0,
    0.2, -0.2, 0.0, 0.6, 0.0, 0.0, 0.0,
)  # fmt: skip
DEFAULT_PELVIS_HEIGHT = 0.76
ZERO_POSE_PELVIS_HEIGHT = 0.793


@dataclass(frozen=True)
class Site:
    body: str
    pos: Vec3
    rpy: Vec3 = (0.0, 0.0, 0.0)


SITES: dict[str, Site] = {
    "imu_in_pelvis": Site("pelvis", (0.04525, 0.0, -0.08339)),
    "imu_in_torso": Site("torso_link", (-0.03959, -0.00224, 0.14792)),
    "d435_head_camera": Site("torso_link", (0.0576235, 0.01753, 0.42987), (0.0, 0.8308, 0.0)),
    "mid360_lidar": Site("torso_link", (0.0002835, 3e-05, 0.41618), (0.0, 0.0401, 0.0)),
    "left_palm": Site("left_wrist_yaw_link", (0.08, 0.0, 0.0)),
    "right_palm": Site("right_wrist_yaw_link", (0.08, 0.0, 0.0)),
    "left_ankle_sole_ref": Site("left_ankle_roll_link", (0.04, 0.0, -0.037)),
    "right_ankle_sole_ref": Site("right_ankle_roll_link", (0.04, 0.0, -0.037)),
}

# Head stereo pair: two cameras either side of the D435 mount, looking along the
# mount's x axis (forward and pitched down).  Width of view is horizontal.
STEREO_BASELINE = 0.06
STEREO_HFOV_DEG = 90.0

# Foot contact: four small spheres under each ankle_roll_link.
FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")
FOOT_CONTACT_POINTS: tuple[Vec3, ...] = (
    (-0.05, 0.025, -0.03), (-0.05, -0.025, -0.03), (0.12, 0.03, -0.03), (0.12, -0.03, -0.03),
)  # fmt: skip
FOOT_SPHERE_RADIUS = 0.005
FOOT_FRICTION = 0.6
