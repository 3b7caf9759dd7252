"""Scripted operators for headless data collection: a task registry and what each task's operator does.

A scripted operator drives exactly the command API a live operator does
(:mod:`ulc_teleop.ui.operator`): two palm targets in the robot frame go through
the :class:`~ulc_teleop.retarget.Retargeter` (whole-body IK -> arms, torso,
pelvis height), walking adds the velocity fields, the commands.MAX_RATE
:class:`~ulc_teleop.controller.processing.RateLimiter` turns it into a feasible
ULC command, and the runner (:mod:`ulc_teleop.tasks.runner`) publishes it on
the bus to the robot node.  Nothing here touches joint targets or the
controller: whether a task succeeds depends on how well the controller tracks
the commands.

Like a human operator, a scripted one *sees* the scene -- the robot's base pose
and the boxes' poses are read from the simulator -- and closes the loop where
a person would (walking up to the table, aiming the hands at a box where it
is now).  It does not correct for a controller that fails to track: if the
pelvis does not lower when the command asks it to, the hands stay short of a
box on the floor, and the episode is (truthfully) labelled a failure.

Each script is a generator over control ticks (see :class:`ScriptContext`):
it yields one :class:`Intent` per 50 Hz tick and reads the newest observation
from the context between yields.  Success is judged from the scene at the end
of the episode (box displacement, box height, box lateral position), never
from the script's own belief.

Tasks (``TASKS``):

``push_box``
    The robot starts 0.85-1.15 m from the table edge, up to 15 cm off-centre
    and turned up to 0.25 rad; it raises both hands above the tabletop's
    height (hanging, they would end under the tabletop's edge and catch it),
    walks up to the table with them raised (velocity commands, closed loop on
    the measured base pose), stops, puts the fingertips on the medium box's
    back face and pushes it 15 cm across the table.  Success: the box moved
    >= 6 cm and still rests on the table, the robot standing.
``floor_lift``
    A 1 kg box (20 x 30 x 20 cm) lies on the floor 0.39-0.43 m in front of
    the pelvis (closer, the squatting shins hit it).  The hands go to either
    side of it -- the IK asks for the pelvis at ~0.42 m and the torso pitched
    ~1.2 rad -- squeeze it (palm targets 20 cm inside the faces: the arms' PD
    is soft), lift it straight up clear of the knees, then in to the chest,
    and keep raising while it hangs below table height (the arms sag under
    the load).  Success: the box's bottom within 5 cm of table height (0.75 m)
    or above at the end, the robot standing.
``handover_twist``
    The robot stands at the table; the small box sits on the table to one side
    (bearing 36-43 degrees).  The operator raises the hands, twists the torso
    toward the box, takes it between both hands, carries it across to the
    mirrored bearing by twisting the torso the other way, sets it down and
    lets go.  Success: the box rests flat on the table on the other side of
    the robot (>= 12 cm across the centre line), the robot standing.

Grasps are friction grasps between two flat hands (the G1 model has no
fingers); MuJoCo's soft contacts let a held box creep down a few cm/s, which
the scripts budget for (grip below the centre, short holds).  Known limits,
checked with the validation-only oracle tracker in :mod:`ulc_teleop.tasks.runner`:
in the floor reach the IK's own hip/waist split tilts the pelvis ~1.2-1.4 rad,
beyond the safety layer's 1 rad tilt trip, so a controller that realises the
torso pitch mostly with the hips would be stopped by the safety layer (one
that bends the waist first stays near 0.7 rad).

The torso twist is the operator's chest yaw: the palm targets are handed to
the IK rotated by minus the twist about the vertical through the pelvis, and
the twist is added to the commanded torso yaw.  The command's torso
orientation is Rz(yaw) Rx(roll) Ry(pitch) in the heading frame, so adding to
the yaw turns the whole retargeted upper body about the vertical by the
twist, about the waist (on the pelvis): arms and torso together put the hands
where the script wants them.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import CONTROL_DT  # the control tick (50 Hz)
from ulc_teleop.controller.frames import axis_quat, rot_y, rot_z, torso_yaw_roll_pitch, yaw_of
from ulc_teleop.controller.processing import RateLimiter, quintic_blend, ramp_within
from ulc_teleop.robots.scenes import TABLE_HEIGHT, TABLE_POS, TABLETOP_BOXES

TABLE_EDGE_X = TABLE_POS[0] - 0.2  # near edge of the table top (x of its back face toward the robot)
TABLE_FAR_X = TABLE_POS[0] + 0.4
TABLE_HALF_Y = 0.45
HAND_HALF_THICKNESS = 0.015  # the hand plate is 3 cm thick (geometry.py), its normal is the palm frame's y
FINGERTIP = 0.035  # palm frame origin -> fingertip edge, along the palm frame's x
UPRIGHT_MIN_HEIGHT = 0.45  # pelvis height below which the robot counts as fallen
# Where unused boxes are parked so they stay out of the way (position, yaw).
PARKED = {
    "box_small": ((0.95, 0.33, TABLE_HEIGHT + TABLETOP_BOXES["box_small"][0][2]), 0.0),
    "box_medium": ((0.95, -0.30, TABLE_HEIGHT + TABLETOP_BOXES["box_medium"][0][2]), 0.0),
    "box_floor": ((-0.4, -1.2, TABLETOP_BOXES["box_floor"][0][2]), 0.0),
}


# ------------------------------------------------------------------------------------------ geometry


def make_pose(position, rotation=None) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = position
    if rotation is not None:
        pose[:3, :3] = rotation
    return pose


def hand_rotation(yaw: float, pitch: float) -> np.ndarray:
    """Palm orientation: fingers (x) along heading ``yaw``, tipped down by ``pitch``; plate normal (y) horizontal."""
    return rot_z(yaw) @ rot_y(pitch)


def wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def interpolate_pose(start: np.ndarray, goal: np.ndarray, s: float) -> np.ndarray:
    """Position linearly, rotation along the geodesic; ``s`` in [0, 1]."""
    out = np.eye(4)
    out[:3, 3] = start[:3, 3] + s * (goal[:3, 3] - start[:3, 3])
    delta = Rotation.from_matrix(start[:3, :3].T @ goal[:3, :3]).as_rotvec()
    out[:3, :3] = start[:3, :3] @ Rotation.from_rotvec(s * delta).as_matrix()
    return out


@dataclass(frozen=True)
class Frame2D:
    """A ground frame: origin (x, y) on the floor, heading ``yaw``; maps world <-> that frame."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def to_local(self, point) -> np.ndarray:
        p = np.asarray(point, dtype=np.float64)
        return rot_z(-self.yaw) @ (p - np.array([self.x, self.y, 0.0]))

    def to_world(self, point) -> np.ndarray:
        return rot_z(self.yaw) @ np.asarray(point, dtype=np.float64) + np.array([self.x, self.y, 0.0])


# ------------------------------------------------------------------------------------------ scene


@dataclass(frozen=True)
class ObjectPose:
    position: np.ndarray
    quat: np.ndarray  # w, x, y, z

    @property
    def yaw(self) -> float:
        return float(yaw_of(self.quat))

    @property
    def up(self) -> np.ndarray:
        """The object's z axis in the world."""
        return Rotation.from_quat(self.quat, scalar_first=True).as_matrix()[:, 2]

    @property
    def flat(self) -> bool:
        """Some face is down (one of the box's axes within ~18 degrees of vertical)."""
        return float(np.abs(Rotation.from_quat(self.quat, scalar_first=True).as_matrix()[2, :]).max()) > 0.95


@dataclass
class SceneInit:
    """The randomized start of an episode: robot base (x, y, yaw) and each box's (x, y, z, yaw).

    Boxes are placed upright; anything not named keeps its scene default.
    """

    robot: tuple[float, float, float] = (0.0, 0.0, 0.0)
    objects: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"robot": [float(v) for v in self.robot],
                "objects": {name: [float(v) for v in pose] for name, pose in self.objects.items()}}

    @classmethod
    def from_json(cls, data: dict) -> SceneInit:
        return cls(robot=tuple(data.get("robot", (0.0, 0.0, 0.0))),
                   objects={name: tuple(pose) for name, pose in data.get("objects", {}).items()})


def _free_joint_address(model, name: str) -> tuple[int, int]:
    joint = model.joint(f"{name}_free")
    return int(joint.qposadr[0]), int(joint.dofadr[0])


def apply_scene(robot, init: SceneInit) -> None:
    """Move the (just reset) robot's base and the boxes to ``init``; velocities zero."""
    import mujoco

    model, data = robot.model, robot.data
    x, y, yaw = init.robot
    data.qpos[0:2] = (x, y)
    data.qpos[3:7] = axis_quat(2, yaw)
    for name, (ox, oy, oz, oyaw) in init.objects.items():
        qpos, dof = _free_joint_address(model, name)
        data.qpos[qpos:qpos + 3] = (ox, oy, oz)
        data.qpos[qpos + 3:qpos + 7] = axis_quat(2, oyaw)
        data.qvel[dof:dof + 6] = 0.0
    data.qvel[0:6] = 0.0
    mujoco.mj_forward(model, data)


def object_pose(robot, name: str) -> ObjectPose:
    qpos, _ = _free_joint_address(robot.model, name)
    q = robot.data.qpos
    return ObjectPose(q[qpos:qpos + 3].copy(), q[qpos + 3:qpos + 7].copy())


def box_half(name: str) -> np.ndarray:
    return np.array(TABLETOP_BOXES[name][0])


# ------------------------------------------------------------------------------------------ operator side


@dataclass
class Observation:
    """What the operator knows at a tick: robot state (from the bus) and the scene (its eyes)."""

    t: float  # robot time since the episode started, s
    q: np.ndarray  # 29 joint positions
    torso: np.ndarray  # measured torso yaw, roll, pitch (ULC convention)
    base_pos: np.ndarray  # pelvis position, world
    base_yaw: float
    objects: dict[str, ObjectPose]
    mode: str = "run"
    pelvis_quat: np.ndarray | None = None  # measured (IMU, w x y z): lets the IK compare the real palms with its own

    @property
    def base_frame(self) -> Frame2D:
        return Frame2D(float(self.base_pos[0]), float(self.base_pos[1]), self.base_yaw)


def observation_from_state(state, t: float, objects: dict[str, ObjectPose], mode: str = "run") -> Observation:
    """From a bus RobotState (sim ground truth base pose) or a LowState-like object with base fields."""
    base_quat = np.asarray(state.base_quat if getattr(state, "base_quat", None) is not None else state.pelvis_quat)
    return Observation(t=t, q=np.asarray(state.q), torso=torso_yaw_roll_pitch(np.asarray(state.pelvis_quat), np.asarray(state.torso_quat)),
                       base_pos=np.asarray(state.base_pos), base_yaw=float(yaw_of(base_quat)), objects=objects, mode=mode,
                       pelvis_quat=np.asarray(state.pelvis_quat))


@dataclass
class Intent:
    """One tick of operator input: walking velocity, palm targets (robot frame), torso twist."""

    velocity: np.ndarray
    left: np.ndarray
    right: np.ndarray
    twist: float
    phase: str


def twisted(pose: np.ndarray, twist: float, pivot=(0.0, 0.0)) -> np.ndarray:
    """A robot-frame palm target as seen from a torso twisted by ``twist`` about the vertical through ``pivot`` (x, y)."""
    out = np.eye(4)
    r = rot_z(-twist)
    centre = np.array([pivot[0], pivot[1], 0.0])
    out[:3, :3] = r @ pose[:3, :3]
    out[:3, 3] = r @ (pose[:3, 3] - centre) + centre
    return out


class CommandPipeline:
    """The live operator's command path (ui/operator.py): palms -> Retargeter -> ULC command -> RateLimiter.

    Velocity goes straight into the command's velocity fields; the twist is
    applied as described in the module docstring.  ``last_result`` keeps the
    IK's reachability (palm position errors) for logging.  With
    :meth:`enable_palm_feedback` the measured palms go back into the IK, as the
    console does for a controller that realises the whole-body posture.  Commands
    are clamped into ``command_range`` (the controller's, as the console's are)
    before the rate limiter.
    """

    def __init__(self, retargeter, dt: float = CONTROL_DT, command_range: dict[str, tuple[float, float]] | None = None):
        self.retargeter = retargeter
        self.limiter = RateLimiter(dt=dt)
        self.lower, self.upper = C.range_bounds(command_range)
        self.palm_feedback = False
        self.reset()

    def limit_to(self, command_range: dict[str, tuple[float, float]] | None) -> None:
        """Clamp commands into a controller's ``command_range`` from now on."""
        self.lower, self.upper = C.range_bounds(command_range)

    def enable_palm_feedback(self) -> None:
        """Feed the measured palms back into the IK, kept inside the commands' range."""
        self.retargeter.limit_to(self.lower, self.upper)
        self.palm_feedback = True

    def reset(self) -> None:
        self.limiter.reset(C.default_command())
        self.last_result = None
        self.engaged = False
        self.engagements = 0
        self.frame = Frame2D()  # the robot frame (world ground pose) of the last engage
        self.twist = 0.0

    def engage(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """Start (or restart) following palm targets from the robot's current posture; returns the start palms."""
        palms = self.retargeter.engage(q_joints=np.array(obs.q), height=None, torso=np.array(obs.torso))
        self.engaged = True
        self.engagements += 1
        self.frame = obs.base_frame
        return palms

    def command(self, intent: Intent, obs: Observation | None = None) -> np.ndarray:
        """The next ULC command for ``intent``; ``obs`` (this tick's observation) feeds the palm feedback."""
        target = C.default_command()
        target[C.VELOCITY] = intent.velocity
        if self.engaged:
            # The twist turns the torso about the waist, which sits on the pelvis: pivot at the IK's pelvis.
            pivot = np.array(self.retargeter.robot.get_T_world_frame("pelvis"))[:2, 3] if intent.twist else (0.0, 0.0)
            result = self.retargeter.solve(twisted(intent.left, intent.twist, pivot), twisted(intent.right, intent.twist, pivot),
                                           measured=self._measured_palms(obs, intent.twist, pivot),
                                           walking=bool(np.any(intent.velocity != 0.0)))
            target = result.apply_to(target)
            target[C.index("torso_yaw")] += intent.twist
            self.last_result = result
            self.twist = float(intent.twist)
        return ramp_within(self.limiter, target, self.lower, self.upper)


    def _measured_palms(self, obs: Observation | None, twist: float, pivot) -> tuple[np.ndarray, np.ndarray] | None:
        """The real palms as the IK sees them (the twist taken out, like its targets'), or None without feedback."""
        if not self.palm_feedback or obs is None or obs.pelvis_quat is None:
            return None
        try:
            palms = self.retargeter.measured_palms(obs.q, obs.pelvis_quat)
        except ValueError:  # a non-finite sample: the correction is held
            return None
        return tuple(twisted(palm, twist, pivot) for palm in palms)


class ScriptContext:
    """What a task script works with: the newest observation, the current intent and motion helpers.

    ``engage()`` (re)anchors the robot frame at the robot's current ground pose
    and restarts the IK from the measured posture; the palm targets restart at
    the robot's palms.  ``move()`` / ``hold()`` / ``walk_to()`` are generators
    yielding one :class:`Intent` per tick.
    """

    def __init__(self, pipeline: CommandPipeline, init: SceneInit, obs: Observation):
        self.pipeline, self.init, self.obs = pipeline, init, obs
        self.velocity = np.zeros(3)
        self.left = self.right = np.eye(4)
        self.twist = 0.0
        self.anchor = obs.base_frame
        self.home: tuple[np.ndarray, np.ndarray] = (np.eye(4), np.eye(4))
        self.phase = "start"
        self.notes: dict[str, object] = {}

    # ---- frames and scene -------------------------------------------------------------------
    def engage(self) -> tuple[np.ndarray, np.ndarray]:
        self.anchor = self.obs.base_frame
        palms = self.pipeline.engage(self.obs)
        self.left, self.right = (p.copy() for p in palms)
        self.home = (palms[0].copy(), palms[1].copy())
        self.twist = 0.0
        return palms

    def object(self, name: str) -> ObjectPose:
        return self.obs.objects[name]

    def local(self, point) -> np.ndarray:
        """A world point in the anchored robot frame."""
        return self.anchor.to_local(point)

    def local_yaw(self, yaw: float) -> float:
        return wrap(yaw - self.anchor.yaw)

    # ---- intents -------------------------------------------------------------------------------
    def intent(self, phase: str | None = None) -> Intent:
        if phase is not None:
            self.phase = phase
        return Intent(self.velocity.copy(), self.left.copy(), self.right.copy(), float(self.twist), self.phase)

    def move(self, duration: float, phase: str, left=None, right=None, twist: float | None = None) -> Iterator[Intent]:
        """Quintic motion of the palm targets / twist to the given goals over ``duration`` seconds (standing)."""
        self.velocity = np.zeros(3)
        start_l, start_r, start_t = self.left, self.right, self.twist
        goal_l = start_l if left is None else left
        goal_r = start_r if right is None else right
        goal_t = start_t if twist is None else float(twist)
        steps = max(1, int(round(duration / CONTROL_DT)))
        for i in range(1, steps + 1):
            s = float(quintic_blend(i / steps))
            self.left = interpolate_pose(start_l, goal_l, s)
            self.right = interpolate_pose(start_r, goal_r, s)
            self.twist = start_t + s * (goal_t - start_t)
            yield self.intent(phase)

    def hold(self, duration: float, phase: str) -> Iterator[Intent]:
        yield from self.move(duration, phase)

    FACE_DISTANCE = 0.15  # m: ``walk_to`` faces a goal ahead that is further than this

    def walk_to(self, goal: Frame2D, timeout: float, phase: str = "walk", tolerance: float = 0.03,
                yaw_tolerance: float = 0.05) -> Iterator[Intent]:
        """Walk (hands held) until the pelvis is at ``goal`` (world ground frame); closed loop on the base pose.

        Proportional control in the heading frame, bounded to a calm walking
        speed; the rate limiter ramps the command.  Further than
        ``FACE_DISTANCE`` from a goal ahead the robot turns to face it, as a
        person walks, rather than side-stepping: small sideways commands are
        the ones a policy follows least (ULC v6 did not close 0.13 m sideways
        in 9 s with its hands raised).  Ends within tolerance or at ``timeout``
        seconds (the script goes on from wherever the robot is).
        """
        start = self.obs.t
        while self.obs.t - start < timeout:
            frame = self.obs.base_frame
            error = frame.to_local([goal.x, goal.y, 0.0])
            distance = float(np.hypot(error[0], error[1]))
            yaw_error = wrap(goal.yaw - frame.yaw)
            if distance < tolerance and abs(yaw_error) < yaw_tolerance:
                break
            if distance > self.FACE_DISTANCE and error[0] > 0.0:
                yaw_error = float(np.arctan2(error[1], error[0]))
            self.velocity = np.array([
                np.clip(1.5 * error[0], -0.2, 0.4),
                np.clip(0.8 * error[1], -0.15, 0.15),  # gentle: the pelvis sways ~5 cm sideways per step
                np.clip(2.0 * yaw_error, -0.5, 0.5),
            ])
            yield self.intent(phase)
        self.notes[f"{phase}_seconds"] = round(self.obs.t - start, 3)
        self.velocity = np.zeros(3)


@dataclass
class Outcome:
    success: bool
    reason: str
    metrics: dict[str, float]


def _standing(obs: Observation) -> bool:
    return obs.mode != "damp" and float(obs.base_pos[2]) >= UPRIGHT_MIN_HEIGHT


def _outcome(success: bool, obs: Observation, reason_ok: str, reason_fail: str, metrics: dict) -> Outcome:
    metrics = {k: round(float(v), 4) for k, v in metrics.items()}
    metrics["base_height"] = round(float(obs.base_pos[2]), 4)
    if not _standing(obs):
        return Outcome(False, f"the robot fell or the safety layer tripped (mode {obs.mode}); {reason_fail}", metrics)
    return Outcome(bool(success), reason_ok if success else reason_fail, metrics)


# ------------------------------------------------------------------------------------------ tasks


class Task:
    """A scripted task: how to randomize the scene, the operator script, and the success test."""

    name: str = ""
    description: str = ""  # the LeRobot task string (language instruction)
    scene: str = "tabletop"
    max_seconds: float = 20.0
    box: str = ""

    def sample(self, rng: np.random.Generator) -> SceneInit:
        raise NotImplementedError

    def script(self, ctx: ScriptContext) -> Iterator[Intent]:
        raise NotImplementedError

    def evaluate(self, init: SceneInit, obs: Observation) -> Outcome:
        raise NotImplementedError

    def summary(self) -> str:
        return f"{self.name:15s} {self.description}"


class PushBox(Task):
    name = "push_box"
    description = "Walk up to the table and push the box across it with both hands."
    max_seconds = 20.0
    box = "box_medium"
    PUSH = 0.15  # m the hands advance past the box's back face
    SUCCESS_DISPLACEMENT = 0.06
    REACH = 0.30  # box back face this far ahead of the pelvis when pushing starts
    CLEARANCE = 0.20  # pelvis kept at least this far behind the table edge
    RAISED_HEIGHT = 0.86  # m, the palms walked up to the table: clear of the tabletop (0.75 m) with the arms' sag
    # Fingertips this share of the box's half height above the centre of its back face: the real
    # palms sag ~6 cm under the IK's, and aimed at the centre they dragged on the tabletop.
    CONTACT_HEIGHT = 0.25

    def sample(self, rng):
        half = box_half(self.box)
        back = TABLE_EDGE_X + rng.uniform(0.06, 0.13)
        box = (back + half[0], rng.uniform(-0.12, 0.12), TABLE_HEIGHT + half[2], rng.uniform(-0.2, 0.2))
        robot = (rng.uniform(-0.7, -0.4), rng.uniform(-0.15, 0.15), rng.uniform(-0.25, 0.25))
        objects = {name: (*pose[0], pose[1]) for name, pose in PARKED.items() if name != self.box}
        objects[self.box] = box
        return SceneInit(robot=robot, objects=objects)

    def script(self, ctx):
        ctx.engage()
        yield from ctx.hold(0.6, "stand")
        # Hands up first, far from the table, and walked up to it raised: the hanging hands sit
        # ~0.2 m ahead of the pelvis, under the tabletop's near edge once the robot stands at the
        # table, and raised there they caught its underside (the policy, shoved by the table,
        # stepped 0.3 m back from it).
        raised = [make_pose([pose[0, 3], pose[1, 3], self.RAISED_HEIGHT], hand_rotation(0.0, 0.35)) for pose in ctx.home]
        yield from ctx.move(1.2, "raise", left=raised[0], right=raised[1])
        box = ctx.object(self.box)
        half = box_half(self.box)
        back_x = box.position[0] - half[0] * abs(np.cos(box.yaw)) - half[1] * abs(np.sin(box.yaw))
        goal = Frame2D(min(back_x - self.REACH, TABLE_EDGE_X - self.CLEARANCE), float(box.position[1]), 0.0)
        # 5 cm, 0.1 rad: ULC does not step for the smaller commands closer in (it stalled 4 cm off for 5 s).
        yield from ctx.walk_to(goal, timeout=9.0, tolerance=0.05, yaw_tolerance=0.1)
        yield from ctx.hold(1.2, "settle")
        ctx.engage()
        # Aim at the box where it is now, from where the robot stopped.
        box = ctx.object(self.box)
        yaw = ctx.local_yaw(box.yaw)
        to_local = lambda p: ctx.local(box.position + rot_z(box.yaw) @ p)  # noqa: E731 -- box frame -> robot frame
        rotation = hand_rotation(yaw, 0.35)
        tip = rotation[:, 0] * FINGERTIP
        palms = {}
        for side, y in (("left", 0.06), ("right", -0.06)):
            contact = to_local([-half[0], y, self.CONTACT_HEIGHT * half[2]])
            palms[side] = (make_pose(contact - tip - rot_z(yaw) @ [0.05, 0, 0], rotation),
                           make_pose(contact - tip + rot_z(yaw) @ [self.PUSH, 0, 0], rotation))
        yield from ctx.move(1.4, "reach", left=palms["left"][0], right=palms["right"][0])
        yield from ctx.move(2.2, "push", left=palms["left"][1], right=palms["right"][1])
        yield from ctx.hold(0.4, "push")
        yield from ctx.move(1.2, "retract", left=palms["left"][0], right=palms["right"][0])
        yield from ctx.move(1.0, "retract", left=ctx.home[0], right=ctx.home[1])  # raised, clear of the table
        yield from ctx.hold(0.6, "done")

    def evaluate(self, init, obs):
        start = np.array(init.objects[self.box][:3])
        box = obs.objects[self.box]
        moved = float(np.linalg.norm(box.position[:2] - start[:2]))
        forward = float(box.position[0] - start[0])
        on_table = box.position[2] > TABLE_HEIGHT + box_half(self.box)[2] - 0.02 and box.up[2] > 0.9
        success = moved >= self.SUCCESS_DISPLACEMENT and on_table
        why = f"box moved {moved * 100:.1f} cm ({forward * 100:+.1f} cm forward)" + ("" if on_table else ", off the table or tipped")
        return _outcome(success, obs, why, why, {"box_displacement": moved, "box_forward": forward, "box_z": box.position[2]})


class FloorLift(Task):
    name = "floor_lift"
    description = "Squat, take the box from the floor between both hands and lift it to table height."
    max_seconds = 19.0
    box = "box_floor"
    # Palm targets this far inside the box faces: the arms' PD (14 N m/rad) then presses ~15 N per hand, enough
    # to hold the 1 kg box (MuJoCo's soft friction still lets it creep down a few cm/s).
    SQUEEZE = 0.20
    OPEN = 0.06  # clearance to the faces before closing in
    TOLERANCE = 0.05  # box bottom within this of table height (or higher) counts
    # Grip this far above the box's centre: below it, so the hands can creep up the faces by ~12 cm before losing it.
    GRIP_HEIGHT = -0.02
    SAG = 0.12  # the loaded arms hang about this much below their targets: aim higher
    RAISE_MAX = 0.1

    def sample(self, rng):
        robot = (rng.uniform(-0.6, -0.5), rng.uniform(-0.04, 0.04), rng.uniform(-0.1, 0.1))
        frame = Frame2D(*robot)
        local = np.array([rng.uniform(0.39, 0.43), rng.uniform(-0.04, 0.04), 0.0])  # back face clear of the squatting shins
        position = frame.to_world(local)
        yaw = robot[2] + rng.uniform(-0.15, 0.15)
        objects = {self.box: (position[0], position[1], box_half(self.box)[2], yaw)}
        return SceneInit(robot=robot, objects=objects)

    def _side_palms(self, ctx, box: ObjectPose, lateral: float, lift: float, pitch: float) -> tuple[np.ndarray, np.ndarray]:
        """Palm targets on the box's +-y faces, ``lateral`` beyond the face (negative: inside), ``lift`` above its centre."""
        half = box_half(self.box)
        yaw = ctx.local_yaw(box.yaw)
        rotation = hand_rotation(yaw, pitch)
        poses = []
        for sign in (1.0, -1.0):
            offset = rot_z(box.yaw) @ [0.0, sign * (half[1] + HAND_HALF_THICKNESS + lateral), 0.0]
            poses.append(make_pose(ctx.local(box.position + offset) + [0.0, 0.0, lift], rotation))
        return poses[0], poses[1]

    def script(self, ctx):
        ctx.engage()
        yield from ctx.hold(0.6, "stand")
        box = ctx.object(self.box)
        pitch = 0.9
        above = self._side_palms(ctx, box, self.OPEN, self.GRIP_HEIGHT + 0.14, pitch)
        yield from ctx.move(3.2, "reach_down", left=above[0], right=above[1])
        box = ctx.object(self.box)
        around = self._side_palms(ctx, box, self.OPEN, self.GRIP_HEIGHT, pitch)
        yield from ctx.move(1.5, "descend", left=around[0], right=around[1])
        grip = self._side_palms(ctx, box, -self.SQUEEZE, self.GRIP_HEIGHT, pitch)
        yield from ctx.move(1.0, "squeeze", left=grip[0], right=grip[1])
        yield from ctx.hold(0.4, "squeeze")
        # Lift: keep the grip (hands' separation and alignment with the box faces), straight up clear of the knees,
        # then in to the chest at table height.
        half = box_half(self.box)
        yaw = ctx.local_yaw(box.yaw)
        centre = 0.5 * (grip[0][:3, 3] + grip[1][:3, 3])
        offsets = [pose[:3, 3] - centre for pose in grip]
        up = np.array([centre[0], centre[1], 0.50])
        yield from ctx.move(1.6, "lift", *(make_pose(up + o, hand_rotation(yaw, 0.7)) for o in offsets))
        chest = np.array([0.30, 0.0, TABLE_HEIGHT + half[2] + self.SAG + self.GRIP_HEIGHT])
        yield from ctx.move(1.6, "lift", *(make_pose(chest + o, hand_rotation(yaw, 0.5)) for o in offsets))
        # Like an operator watching the box: keep raising the hands while it hangs below table height
        # (the arms' PD sags under the load), by at most RAISE_MAX.
        goal_bottom = TABLE_HEIGHT + 0.03
        raised = 0.0
        for _ in range(int(round(1.2 / CONTROL_DT))):
            error = goal_bottom - (ctx.object(self.box).position[2] - half[2])
            raised = float(np.clip(raised + np.clip(1.0 * error, -0.05, 0.1) * CONTROL_DT, 0.0, self.RAISE_MAX))
            ctx.left = make_pose(chest + offsets[0] + [0, 0, raised], hand_rotation(yaw, 0.5))
            ctx.right = make_pose(chest + offsets[1] + [0, 0, raised], hand_rotation(yaw, 0.5))
            yield ctx.intent("raise")
        ctx.notes["raised"] = round(raised, 3)
        yield from ctx.hold(0.8, "hold")

    def evaluate(self, init, obs):
        box = obs.objects[self.box]
        half = box_half(self.box)
        bottom = float(box.position[2] - half[2])
        lifted = bottom >= TABLE_HEIGHT - self.TOLERANCE
        why = f"box bottom at {bottom:.3f} m (table height {TABLE_HEIGHT:.2f} m)"
        return _outcome(lifted, obs, why, why, {"box_bottom_z": bottom, "box_lift": bottom - (init.objects[self.box][2] - half[2])})


class HandoverTwist(Task):
    name = "handover_twist"
    description = "Take the box from one side of the table with both hands, twist the torso and set it down on the other side."
    max_seconds = 23.0
    box = "box_small"
    SQUEEZE = 0.06
    OPEN = 0.06
    SUCCESS_LATERAL = 0.12  # box centre at least this far across the robot's centre line
    RAISED = 0.22  # radius of the hands' way point over the table edge (robot frame, m)

    def sample(self, rng):
        robot = (TABLE_EDGE_X - rng.uniform(0.19, 0.22), rng.uniform(-0.03, 0.03), rng.uniform(-0.05, 0.05))
        frame = Frame2D(*robot)
        side = float(rng.choice([-1.0, 1.0]))
        angle = side * rng.uniform(0.62, 0.75)
        radius = rng.uniform(0.39, 0.43)
        half = box_half(self.box)
        position = frame.to_world([radius * np.cos(angle), radius * np.sin(angle), 0.0])
        objects = {name: (*pose[0], pose[1]) for name, pose in PARKED.items() if name != self.box}
        objects[self.box] = (position[0], position[1], TABLE_HEIGHT + half[2], robot[2] + angle + rng.uniform(-0.3, 0.3))
        return SceneInit(robot=robot, objects=objects)

    def _grasp(self, ctx, centre_local: np.ndarray, heading: float, lateral: float, lift: float) -> tuple[np.ndarray, np.ndarray]:
        """Palms either side of a box centred at ``centre_local`` (robot frame), fingers along ``heading``."""
        half = box_half(self.box)
        rotation = hand_rotation(heading, 0.5)
        poses = []
        for sign in (1.0, -1.0):
            offset = rot_z(heading) @ [0.0, sign * (half[1] + HAND_HALF_THICKNESS + lateral), lift]
            poses.append(make_pose(centre_local + offset, rotation))
        return poses[0], poses[1]

    def script(self, ctx):
        ctx.engage()
        yield from ctx.hold(0.6, "stand")
        box = ctx.object(self.box)
        centre = ctx.local(box.position)
        bearing = float(np.arctan2(centre[1], centre[0]))
        # A cube: grasp the pair of faces whose normal is closest to the bearing's tangent.
        box_yaw = ctx.local_yaw(box.yaw)
        heading = bearing + wrap(4 * (box_yaw - bearing)) / 4  # box_yaw modulo 90 degrees, nearest the bearing
        ctx.notes.update(start_bearing=round(bearing, 3))
        # The twist follows the box; the hands rise close to the body (clear of the table edge), come over the box
        # and close on its side faces.
        up = [make_pose(pose[:3, 3] * [0.8, 0.8, 0.0] + [0.0, 0.0, centre[2] + 0.2], pose[:3, :3]) for pose in ctx.home]
        yield from ctx.move(1.2, "turn_reach", left=up[0], right=up[1])
        raised = self._grasp(ctx, self.RAISED * np.array([np.cos(bearing), np.sin(bearing), 0.0]) + [0, 0, centre[2] + 0.15],
                             heading, self.OPEN, 0.0)
        yield from ctx.move(1.2, "turn_reach", left=raised[0], right=raised[1], twist=0.6 * bearing)
        above = self._grasp(ctx, centre, heading, self.OPEN, 0.10)
        yield from ctx.move(1.4, "turn_reach", left=above[0], right=above[1], twist=bearing)
        around = self._grasp(ctx, centre, heading, self.OPEN, 0.0)
        yield from ctx.move(1.2, "descend", left=around[0], right=around[1])
        grip = self._grasp(ctx, centre, heading, -self.SQUEEZE, 0.0)
        yield from ctx.move(0.9, "squeeze", left=grip[0], right=grip[1])
        yield from ctx.hold(0.3, "squeeze")
        lift = self._grasp(ctx, centre + [0, 0, 0.06], heading, -self.SQUEEZE, 0.0)
        yield from ctx.move(0.9, "lift", left=lift[0], right=lift[1])
        # Carry: rotate the whole grip about the vertical pelvis axis to the mirrored bearing, twisting with it.
        target = -bearing
        carry = rot_z(target - bearing)
        steps = int(round(3.2 / CONTROL_DT))
        start_l, start_r, start_twist = ctx.left.copy(), ctx.right.copy(), ctx.twist
        for i in range(1, steps + 1):
            s = float(quintic_blend(i / steps))
            turn = rot_z(s * (target - bearing))
            ctx.left = make_pose(turn @ start_l[:3, 3], turn @ start_l[:3, :3])
            ctx.right = make_pose(turn @ start_r[:3, 3], turn @ start_r[:3, :3])
            ctx.twist = start_twist + s * (target - start_twist)
            yield ctx.intent("carry")
        place = carry @ (centre + [0, 0, 0.005])
        down = self._grasp(ctx, place, heading + target - bearing, -self.SQUEEZE, 0.0)
        yield from ctx.move(1.0, "place", left=down[0], right=down[1])
        release = self._grasp(ctx, place, heading + target - bearing, self.OPEN, 0.0)
        yield from ctx.move(0.9, "release", left=release[0], right=release[1])
        clear = self._grasp(ctx, place, heading + target - bearing, self.OPEN, 0.12)
        yield from ctx.move(0.9, "clear", left=clear[0], right=clear[1])
        back = self._grasp(ctx, self.RAISED * np.array([np.cos(target), np.sin(target), 0.0]) + [0, 0, centre[2] + 0.15],
                           heading + target - bearing, self.OPEN, 0.0)
        yield from ctx.move(1.2, "return", left=back[0], right=back[1], twist=0.6 * target)
        up = [make_pose(pose[:3, 3] * [0.8, 0.8, 0.0] + [0.0, 0.0, centre[2] + 0.2], pose[:3, :3]) for pose in ctx.home]
        yield from ctx.move(1.0, "return", left=up[0], right=up[1], twist=0.0)
        yield from ctx.move(1.0, "return", left=ctx.home[0], right=ctx.home[1])
        yield from ctx.hold(0.8, "done")

    def evaluate(self, init, obs):
        start = np.array(init.objects[self.box][:3])
        frame = Frame2D(*init.robot)
        start_y = float(frame.to_local(start)[1])
        box = obs.objects[self.box]
        final = frame.to_local(box.position)
        across = float(-np.sign(start_y) * final[1])  # > 0: on the other side of the centre line
        half = box_half(self.box)
        resting = abs(box.position[2] - (TABLE_HEIGHT + half[2])) < 0.02 and box.flat  # a cube: any face down
        success = across >= self.SUCCESS_LATERAL and resting
        why = (f"box lateral {start_y:+.3f} -> {final[1]:+.3f} m in the robot's start frame"
               + ("" if resting else f", not resting flat on the table (z {box.position[2]:.3f} m)"))
        return _outcome(success, obs, why, why, {"box_start_lateral": start_y, "box_final_lateral": float(final[1]),
                                                  "box_across": across, "box_z": box.position[2]})


TASKS: dict[str, Task] = {task.name: task for task in (PushBox(), FloorLift(), HandoverTwist())}


def get_task(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError:
        raise KeyError(f"unknown task {name!r}; choose one of {', '.join(TASKS)}") from None


def list_tasks() -> list[str]:
    return [task.summary() for task in TASKS.values()]

