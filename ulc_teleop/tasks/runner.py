"""Run scripted task episodes in the simulator and record them as a LeRobot dataset.

Per episode: reset the robot, place robot and boxes from the task's seeded
randomization, then at every 50 Hz tick the scripted operator's intent goes
through the live command pipeline (Retargeter -> ULC command -> RateLimiter),
is published on ``cmd``, the robot node picks it up from the bus and ticks the
sim, and the state and head-camera frames it publishes come back over the bus.
Frames are recorded at the dataset fps: the node renders the head cameras on
the robot-time grid ``k / fps`` and every tick that carries a camera frame is
recorded with its state (the same sampling the bus recorder uses, 20/40 ms
apart at 30 fps).  Each published command is awaited on the node's side before
its tick (as in ``sim_runner``), so a run is deterministic for a given seed
and as fast as the CPU allows.

The success label is computed from the scene at the end and stored with the
episode (:meth:`Recorder.mark`); failed attempts are recorded like successful
ones.  An episode whose robot trips the safety layer (a fall: tilt > 1 rad)
is recorded up to one second after the trip and labelled a failure.

Controllers: ``baseline`` and ``ulc`` (``sim_runner.make_controller``), and
``oracle`` -- :class:`OracleController`, a validation-only ideal tracker that
shows whether a task script works when the commands are tracked (it is not a
robot controller; its episodes say so in their controller info).  What replay needs to reproduce an episode -- scene, initial robot and box
poses, the seed -- goes into ``meta/ulc_teleop_tasks.json``, and the simulator's
base pose at every recorded frame into ``meta/ulc_teleop_tasks/episode_NNNNNN.npz``
(neither is touched by LeRobot or by the recorder's crash recovery).
"""

from __future__ import annotations

import io
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ulc_teleop import report_json
from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import CONTROL_DT, CONTROLLER_NAMES, Controller
from ulc_teleop.controller.frames import rot_z, zxy_angles
from ulc_teleop.tasks.scripted import (
    CommandPipeline,
    Frame2D,
    Observation,
    SceneInit,
    ScriptContext,
    Task,
    apply_scene,
    get_task,
    object_pose,
    observation_from_state,
)
from ulc_teleop.transport import messages as M

TASK_SIDECAR = "meta/ulc_teleop_tasks.json"
TRAJECTORY_DIR = "meta/ulc_teleop_tasks"
TASK_SIDECAR_FORMAT = "ulc_teleop.tasks/1"
MESSAGE_TIMEOUT = 5.0  # s of wall time for a message to cross the (local) bus
AFTER_TRIP_SECONDS = 1.0  # keep recording this long after a safety trip, then end the episode
OBJECTS = ("box_small", "box_medium", "box_floor")


def stderr_log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------ the sim on the bus


@dataclass
class Step:
    state: object  # the RobotState message of this tick (from the bus)
    mode: str
    images: tuple[object, object] | None  # left, right CameraFrame messages when this tick rendered the cameras
    latency: float


class SimSession:
    """A MuJoCo G1 under a controller behind a RobotNode, driven over a local bus one tick at a time."""

    def __init__(self, scene: str, controller, camera_fps: float = 0.0, camera_size: tuple[int, int] = (320, 240),
                 max_tilt: float | None = None):
        from ulc_teleop.robots.mujoco_backend import MujocoG1
        from ulc_teleop.transport.bus import Bus

        self.controller = controller
        self.camera_fps = float(camera_fps)
        self.camera_size = tuple(camera_size)
        self.max_tilt = max_tilt
        self.robot = MujocoG1(scene=scene, realtime=False)
        self.robot.connect()
        self.bus = Bus()
        self._source = M.new_source("task")
        self._state = self.bus.latest("state")
        self._cameras = (self.bus.latest("camera/left"), self.bus.latest("camera/right"))
        self._states_seen = 0
        self._frames_seen = 0
        self.node = None

    def start(self, prepare: Callable | None = None):
        """Reset the robot (``prepare(robot)`` places it and the scene), start a fresh node; returns the LowState."""
        from ulc_teleop.app.robot_node import NodeConfig, RobotNode

        self.end()
        self.robot.reset()
        if prepare is not None:
            prepare(self.robot)
        self.node = RobotNode(self.bus, self.robot, self.controller,
                              NodeConfig(camera_fps=self.camera_fps, camera_size=self.camera_size, jpeg_quality=None))
        if self.max_tilt is not None:
            self.node.loop.safety.config.max_tilt = self.max_tilt
        self._seq = 0
        self._next_camera = 0.0
        return self.node.loop.state

    def step(self, command: np.ndarray) -> Step:
        """Publish ``command`` on ``cmd``, tick the node once, and collect what it published."""
        now = time.time()
        self.bus.publish("cmd", M.Command(values=command, seq=self._seq, stamp=now, operator_stamp=now, source=self._source))
        self._seq += 1
        if not self.node.wait_for_command(self._seq, MESSAGE_TIMEOUT):
            raise RuntimeError(f"command {self._seq} did not reach the robot node within {MESSAGE_TIMEOUT} s")
        result = self.node.tick()
        state = self._state.wait(MESSAGE_TIMEOUT, after=self._states_seen)
        if state is None:
            raise RuntimeError("the robot node's state did not come back over the bus")
        self._states_seen += 1
        images = None
        # The node renders when robot time reaches its next camera slot; same arithmetic here.
        if self.camera_fps > 0 and result.state.time >= self._next_camera:
            self._next_camera += 1.0 / self.camera_fps
            frames = tuple(latest.wait(MESSAGE_TIMEOUT, after=self._frames_seen) for latest in self._cameras)
            if any(frame is None for frame in frames):
                raise RuntimeError("the head camera frames did not come back over the bus")
            self._frames_seen += 1
            if any(abs(frame.time - state.time) > 1e-9 for frame in frames):
                raise RuntimeError(f"camera frames at t={frames[0].time:.3f} s do not belong to the state at t={state.time:.3f} s")
            images = frames
        return Step(state=state, mode=result.mode.value, images=images, latency=state.stamp - now)

    def end(self) -> None:
        if self.node is not None:
            self.node.close()
            self.node = None

    def close(self) -> None:
        self.end()
        self.bus.close()
        self.robot.disconnect()

    def __enter__(self) -> SimSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ------------------------------------------------------------------------------------------ validation oracle


class OracleController(Controller):
    """Validation only: an *ideal* command tracker for checking the task scripts, not a robot controller.

    It realises the scripted operator's retargeted pose exactly the way the
    commands ask for, so a task that fails under it has a bug in its script,
    and one that succeeds shows the script works given a controller that
    tracks.  It cheats in two ways no real controller can: a gantry (an
    external wrench on the pelvis, PD in the world) holds the pelvis at the
    whole-body IK's pelvis pose (height, pitch, hip shift for balance), and
    walking moves the whole robot kinematically by the commanded velocity.
    The joints do run on the motors' PD: legs and waist toward the IK's joint
    solution (the waist turned by the operator's twist), arms toward the
    command's arm targets, so contact forces (pushing, squeezing, lifting a
    box) are the arms' real PD forces.  The gantry also carries the robot's
    own weight (an upward force of m g on every robot body; the boxes keep
    their weight), so the joints' PD tracks like a gravity-compensated arm.  Episodes recorded with it say ``oracle``.
    """

    name = "oracle"
    policy_version = "validation-only (gantry + IK state)"
    capabilities = ("velocity", "yaw_rate", "height", "torso_yaw", "torso_pitch", "torso_roll", "arms")
    command_range: dict = {}

    # The gantry cannot let the robot fall, so the safety layer's tilt trip (1 rad) is relaxed to this: the IK's own
    # hip/waist split tilts the pelvis up to ~1.4 rad in a floor reach (see the report of floor_lift).
    MAX_TILT = 1.6

    def __init__(self, pipeline: CommandPipeline):
        self.pipeline = pipeline
        self.robot = None

    def attach(self, robot) -> None:
        self.robot = robot
        model = robot.model
        self._pelvis = model.body("pelvis").id
        # The robot's bodies: the pelvis and everything below it in the tree.
        self._bodies = np.array([b for b in range(model.nbody) if self._descends(model, b, self._pelvis)])

    @staticmethod
    def _descends(model, body: int, root: int) -> bool:
        while body > 0:
            if body == root:
                return True
            body = int(model.body_parentid[body])
        return False

    def reset(self, state) -> None:
        from ulc_teleop.controller.frames import yaw_of

        data = self.robot.data
        self._stance = Frame2D(float(data.qpos[0]), float(data.qpos[1]), float(yaw_of(data.qpos[3:7])))
        self._engagements = -1
        self._last = None
        # The gantry carries the robot's weight: each robot body gets its weight back at its centre of mass.
        model = self.robot.model
        data.xfrc_applied[:] = 0.0
        data.xfrc_applied[self._bodies, :3] = -model.body_mass[self._bodies, None] * model.opt.gravity[None, :]

    def compute(self, state, command: np.ndarray) -> np.ndarray:
        from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS

        pipeline = self.pipeline
        if pipeline.engagements != self._engagements:
            self._engagements = pipeline.engagements
            self._stance = pipeline.frame
        velocity = np.asarray(command[C.VELOCITY], dtype=np.float64)
        if np.any(np.abs(velocity) > 1e-9):
            self._walk(velocity)
        targets = np.array(G1_JOINTS.default, dtype=np.float64)
        if pipeline.engaged:
            ik = pipeline.retargeter
            targets = np.array(ik.joint_positions(), dtype=np.float64)
            pelvis = np.array(ik.robot.get_T_world_frame("pelvis"))
            if pipeline.twist:
                # The command's torso is the IK's turned about the vertical by the twist; the waist joints
                # (yaw, roll, pitch: R = Rz Rx Ry relative to the pelvis) that realise it on the IK's pelvis:
                torso = rot_z(pipeline.twist) @ np.array(ik.robot.get_T_world_frame("torso_link"))[:3, :3]
                waist = [G1_JOINTS.names.index(f"waist_{n}_joint") for n in ("yaw", "roll", "pitch")]
                targets[waist] = zxy_angles(pelvis[:3, :3].T @ torso)
            self._gantry(pelvis)
        targets[ARM_JOINTS] = command[C.ARMS]
        return targets

    def _walk(self, velocity: np.ndarray) -> None:
        """Move the stance frame by one tick of the commanded (vx, vy, wz), heading frame (the pelvis follows)."""
        old = self._stance
        dxy = rot_z(old.yaw)[:2, :2] @ velocity[:2] * CONTROL_DT
        self._stance = Frame2D(old.x + dxy[0], old.y + dxy[1], old.yaw + velocity[2] * CONTROL_DT)

    def _gantry(self, pelvis_in_ik: np.ndarray) -> None:
        """Put the pelvis at the IK's pose (in the stance frame), with the velocity that got it there."""
        from scipy.spatial.transform import Rotation

        data, stance = self.robot.data, self._stance
        position = stance.to_world(pelvis_in_ik[:3, 3])
        rotation = rot_z(stance.yaw) @ pelvis_in_ik[:3, :3]
        if self._last is not None:
            last_position, last_rotation = self._last
            data.qvel[0:3] = (position - last_position) / CONTROL_DT
            data.qvel[3:6] = Rotation.from_matrix(last_rotation.T @ rotation).as_rotvec() / CONTROL_DT  # body frame
        else:
            data.qvel[0:6] = 0.0
        data.qpos[0:3] = position
        data.qpos[3:7] = Rotation.from_matrix(rotation).as_quat(scalar_first=True)
        self._last = (position, rotation)


def make_task_controller(name: str, pipeline: CommandPipeline):
    if name == "oracle":
        return OracleController(pipeline)
    from ulc_teleop.sim_runner import make_controller

    control = make_controller(name, trained_ranges=True)
    pipeline.limit_to(control.command_range)  # what the console would let an operator send it
    if "height" in control.capabilities:  # a whole-body controller (ULC): hands closed through the robot, as in the console
        pipeline.enable_palm_feedback()
    return control


# ------------------------------------------------------------------------------------------ sidecar


def read_task_sidecar(root: Path | str) -> dict:
    """``meta/ulc_teleop_tasks.json`` of a dataset (empty dict when it has none)."""
    path = Path(root) / TASK_SIDECAR
    return json.loads(path.read_text()) if path.exists() else {}


def trajectory_path(root: Path | str, episode: int) -> Path:
    return Path(root) / TRAJECTORY_DIR / f"episode_{episode:06d}.npz"


def _store_episode(root: Path, index: int, entry: dict, trajectory: dict[str, np.ndarray]) -> None:
    from ulc_teleop.recording.recorder import write_atomic

    sidecar = read_task_sidecar(root) or {"format": TASK_SIDECAR_FORMAT, "episodes": {}}
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **trajectory)
    write_atomic(trajectory_path(root, index), buffer.getvalue())
    sidecar["episodes"][str(index)] = entry
    write_atomic(root / TASK_SIDECAR, json.dumps(sidecar, indent=1).encode())


# ------------------------------------------------------------------------------------------ running tasks


@dataclass
class EpisodeResult:
    index: int
    task: str
    success: bool
    reason: str
    metrics: dict
    frames: int
    sim_seconds: float
    wall_seconds: float
    seed: list[int]
    phases: dict[str, float] = field(default_factory=dict)


@dataclass
class RunSummary:
    task: str
    controller: str
    root: Path
    episodes: list[EpisodeResult]
    wall_seconds: float

    @property
    def successes(self) -> int:
        return sum(e.success for e in self.episodes)

    @property
    def episodes_per_hour(self) -> float:
        return 3600.0 * len(self.episodes) / self.wall_seconds if self.wall_seconds > 0 else float("nan")

    @property
    def realtime_factor(self) -> float:
        sim = sum(e.sim_seconds for e in self.episodes)
        return sim / self.wall_seconds if self.wall_seconds > 0 else float("nan")


def episode_seed(seed: int, k: int) -> list[int]:
    """The seed of the k-th episode of a run: reproducible per (run seed, k)."""
    return [int(seed), int(k)]


def _objects(robot) -> dict:
    return {name: object_pose(robot, name) for name in OBJECTS if _has_body(robot, name)}


def _has_body(robot, name: str) -> bool:
    try:
        robot.model.body(name)
    except KeyError:
        return False
    return True


def run_episode(session: SimSession, pipeline: CommandPipeline, task: Task, init: SceneInit, *,
                on_frame: Callable[[Step], None] | None = None, max_seconds: float | None = None) -> tuple:
    """Run one scripted episode.

    Returns (outcome, recorded frames, sim seconds, trajectory {robot_time, base_pos, base_quat} per frame,
    phase start times, the script's notes).
    """
    from ulc_teleop.controller.frames import torso_yaw_roll_pitch

    low = session.start(lambda robot: apply_scene(robot, init))
    robot = session.robot
    start_obs = Observation(t=0.0, q=np.asarray(low.q),
                            torso=torso_yaw_roll_pitch(low.pelvis_imu.quaternion, low.torso_imu.quaternion),
                            base_pos=robot.sim.base_position(), base_yaw=float(init.robot[2]), objects=_objects(robot),
                            pelvis_quat=np.asarray(low.pelvis_imu.quaternion))
    pipeline.reset()
    ctx = ScriptContext(pipeline, init, start_obs)
    script = task.script(ctx)
    limit = task.max_seconds if max_seconds is None else min(task.max_seconds, max_seconds)
    frames, trip_time, obs = 0, None, start_obs
    trajectory = {"robot_time": [], "base_pos": [], "base_quat": []}
    phases: dict[str, float] = {}
    while True:
        try:
            intent = next(script)
        except StopIteration:
            break
        phases.setdefault(intent.phase, round(obs.t, 3))
        step = session.step(pipeline.command(intent, obs))
        state = step.state
        obs = observation_from_state(state, float(state.time), _objects(robot), step.mode)
        ctx.obs = obs
        if step.images is not None:
            frames += 1
            trajectory["robot_time"].append(state.time)
            trajectory["base_pos"].append(np.asarray(state.base_pos))
            trajectory["base_quat"].append(np.asarray(state.base_quat))
            if on_frame is not None:
                on_frame(step)
        if step.mode == "damp" and trip_time is None:
            trip_time = obs.t
        if trip_time is not None and obs.t - trip_time >= AFTER_TRIP_SECONDS:
            break
        if obs.t >= limit - 1e-9:
            break
    outcome = task.evaluate(init, obs)
    if trip_time is not None:
        outcome.metrics["safety_trip_time"] = round(trip_time, 3)
    trajectory = {k: np.asarray(v, dtype=np.float64) for k, v in trajectory.items()}
    return outcome, frames, float(obs.t), trajectory, phases, ctx.notes


def run_task(task_name: str, episodes: int, dataset_root: Path | str, repo_id: str = "local/ulc_teleop_tasks", *,
             seed: int = 0, controller: str = "ulc", fps: int | None = None, image_size: tuple[int, int] | None = None,
             vcodec: str | None = None, max_seconds: float | None = None, log: Callable[[str], None] = stderr_log) -> RunSummary:
    """Run and record ``episodes`` episodes of a scripted task into the dataset at ``dataset_root`` (appending)."""
    from ulc_teleop.recording.recorder import Recorder
    from ulc_teleop.retarget import Retargeter

    task = get_task(task_name)
    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    root = Path(dataset_root)
    pipeline = CommandPipeline(Retargeter())
    control = make_task_controller(controller, pipeline)
    info = {"name": control.name, "policy_version": control.policy_version}
    recorder = Recorder(root, repo_id, fps=fps, image_size=image_size, vcodec=vcodec, controller_info=info)
    results: list[EpisodeResult] = []
    wall_start = time.perf_counter()
    try:
        oracle = isinstance(control, OracleController)
        with SimSession(task.scene, control, camera_fps=recorder.fps, camera_size=recorder.image_size,
                        max_tilt=OracleController.MAX_TILT if oracle else None) as session:
            if oracle:
                control.attach(session.robot)
            for k in range(episodes):
                episode_start = time.perf_counter()
                rng_seed = episode_seed(seed, k)
                init = task.sample(np.random.default_rng(rng_seed))
                recorder.start_episode(task.description)

                def record(step: Step) -> None:
                    left, right = step.images
                    recorder.add_frame(step.state, left.image, right.image, step.latency, (left.time, right.time))

                outcome, frames, sim_seconds, trajectory, phases, notes = run_episode(
                    session, pipeline, task, init, on_frame=record, max_seconds=max_seconds)
                recorder.mark(outcome.success)
                index = recorder.save_episode()
                wall = time.perf_counter() - episode_start
                entry = {
                    "task_name": task.name, "task": task.description, "scene": task.scene, "seed": rng_seed,
                    "controller": info, "init": init.to_json(), "initial_pose": "default",
                    "success": outcome.success, "reason": outcome.reason, "metrics": outcome.metrics,
                    "frames": frames, "sim_seconds": round(sim_seconds, 3), "wall_seconds": round(wall, 2),
                    "phases": phases, "notes": notes, "fps": recorder.fps,
                }
                _store_episode(root, index, entry, trajectory)
                result = EpisodeResult(index, task.name, outcome.success, outcome.reason, outcome.metrics, frames,
                                       sim_seconds, wall, rng_seed, phases)
                results.append(result)
                log(f"episode {index} ({task.name}, seed {rng_seed}): {'SUCCESS' if outcome.success else 'failure'} -- "
                    f"{outcome.reason}; {frames} frames, {sim_seconds:.1f} s sim in {wall:.1f} s wall "
                    f"({sim_seconds / wall:.2f}x real time)")
    finally:
        recorder.close()
    return RunSummary(task.name, controller, root, results, time.perf_counter() - wall_start)


def format_summary(summary: RunSummary) -> str:
    n = len(summary.episodes)
    lines = [
        f"task {summary.task} with the {summary.controller} controller: {summary.successes}/{n} successful "
        f"({100.0 * summary.successes / max(n, 1):.0f}%)",
        f"recorded {n} episode(s), {sum(e.frames for e in summary.episodes)} frames into {summary.root}",
        f"throughput: {summary.episodes_per_hour:.0f} episodes/hour ({summary.realtime_factor:.2f}x real time, "
        f"{summary.wall_seconds:.1f} s wall)",
    ]
    return "\n".join(lines)




# ------------------------------------------------------------------------------------------ ulc-teleop task


def run_cli(args) -> int:
    """``ulc-teleop task``: list the tasks, or run and record episodes of one."""
    from ulc_teleop.tasks.scripted import TASKS, list_tasks

    if args.list:
        for line in list_tasks():
            print(line)
        return 0
    if args.name is None:
        print("ulc-teleop task: name a task (or --list): " + ", ".join(TASKS), file=sys.stderr)
        return 2
    if args.name not in TASKS:
        print(f"ulc-teleop task: unknown task {args.name!r}; choose one of {', '.join(TASKS)}", file=sys.stderr)
        return 2
    if args.dataset_root is None:
        print("ulc-teleop task: --dataset-root is required", file=sys.stderr)
        return 2
    if args.episodes < 1:
        print("ulc-teleop task: --episodes must be >= 1", file=sys.stderr)
        return 2
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    if args.controller != "oracle":
        from ulc_teleop.sim_runner import make_controller

        try:
            make_controller(args.controller)
        except (ImportError, OSError, ValueError) as error:
            print(f"ulc-teleop task: cannot build the {args.controller!r} controller: {error}", file=sys.stderr)
            return 2
    image_size = None
    if args.image_size:
        from ulc_teleop.recording.recorder import parse_size

        image_size = parse_size(args.image_size)
    try:
        summary = run_task(args.name, args.episodes, args.dataset_root, args.repo_id, seed=args.seed, controller=args.controller,
                           fps=args.fps, image_size=image_size, vcodec=args.vcodec, max_seconds=args.max_seconds)
    except (ValueError, RuntimeError, OSError) as error:  # RuntimeError: a RecordingError, or a bus that timed out
        print(f"ulc-teleop task: {error}", file=sys.stderr)
        return 1
    print(format_summary(summary))
    if args.json:
        data = {"task": summary.task, "controller": summary.controller, "root": str(summary.root),
                "successes": summary.successes, "episodes": [vars(e) for e in summary.episodes],
                "wall_seconds": summary.wall_seconds, "episodes_per_hour": summary.episodes_per_hour,
                "realtime_factor": summary.realtime_factor}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(report_json.dumps(data))
    return 0


def add_arguments(parser) -> None:
    parser.add_argument("name", nargs="?", metavar="NAME", help="the task: push_box, floor_lift or handover_twist (see --list)")
    parser.add_argument("--list", action="store_true", help="list the scripted tasks and exit")
    parser.add_argument("--episodes", type=int, default=1, metavar="N", help="episodes to run and record (default 1)")
    parser.add_argument("--dataset-root", metavar="DIR", help="the dataset directory; appended to if it exists")
    parser.add_argument("--repo-id", default="local/ulc_teleop_tasks", help="LeRobot repo id (a name only: nothing is pushed)")
    parser.add_argument("--seed", type=int, default=0, help="episode k randomizes the scene from seed (S, k)")
    parser.add_argument("--controller", default="ulc", choices=(*CONTROLLER_NAMES, "oracle"),
                        help="ulc (default: the shipped policy, as the console drives) or baseline; oracle is a "
                             "validation-only ideal tracker (gantry-held pelvis at the IK pose, not a robot controller) "
                             "for checking that the scripts work")
    parser.add_argument("--fps", type=int, help="dataset fps (default 30, or the existing dataset's)")
    parser.add_argument("--image-size", metavar="WxH", help="stored camera size (default 320x240, or the existing dataset's)")
    parser.add_argument("--vcodec", help="video encoder (default libsvtav1, or the existing dataset's)")
    parser.add_argument("--max-seconds", type=float, metavar="S", help="cut episodes at this robot time (labelled at the cut)")
    parser.add_argument("--json", metavar="PATH", help="also write the run summary as JSON")
