"""Command replay: re-execute a recorded episode's ULC commands in the simulator and measure tracking drift.

``ulc-teleop replay DATASET_ROOT --repo-id ID --episode K [--controller baseline|ulc] [--max-drift RAD]``

(the controller defaults to the one that recorded the episode)

The episode's ``action`` column -- the ULC command the controller used at
each recorded frame -- is streamed at the 50 Hz control rate (linearly
interpolated on robot time between the recorded frames, 30 fps by default)
over the bus to a robot node running the chosen controller in MuJoCo, from
the same initial pose, and the resulting motion is compared with the
recorded one frame by frame:

* joint positions: RMS over frames and joints (rad), the worst frame's RMS,
  and the RMS per joint group (legs, waist, arms);
* root (pelvis) height: RMS and maximum error (m);
* base position: final and maximum horizontal error (m), when the dataset
  recorded the simulator's base pose (scripted tasks do, in
  ``meta/ulc_teleop_tasks``).

Initial pose: an episode recorded by ``ulc-teleop task`` restarts from exactly
its recorded start (the robot's keyframe at robot time 0 plus the task's
robot and box placement), so replaying it with the controller that recorded
it checks determinism and reproduces the episode up to float32 rounding of
the stored commands and the interpolation between frames.  Any other episode
starts from its first recorded frame: joint positions and velocities, root
height, pelvis orientation and angular velocity (base position at the origin
unless recorded), in the flat scene unless ``--scene`` says otherwise.

This is the gate before replaying an episode on a real robot: if the
commands do not reproduce the motion in simulation with the controller that
will run them, they will not on the robot either.  The command exits 1 when
a drift exceeds its threshold (``--max-drift`` for the joint RMS,
``--max-height-drift``, ``--max-base-drift``), 2 when the episode cannot be
replayed at all.
"""

from __future__ import annotations

import json
import os
import sys
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ulc_teleop import report_json
from ulc_teleop.controller.base import CONTROL_DT, CONTROLLER_NAMES

DEFAULT_MAX_DRIFT = 0.05  # rad, joint position RMS
DEFAULT_MAX_HEIGHT_DRIFT = 0.03  # m, worst root height error
DEFAULT_MAX_BASE_DRIFT = 0.10  # m, worst horizontal base position error


class ReplayError(RuntimeError):
    """The episode cannot be replayed (missing, unreadable, not a ulc_teleop dataset, no controller for it)."""


# ------------------------------------------------------------------------------------------ reading an episode


@dataclass
class RecordedEpisode:
    index: int
    fps: int
    task: str
    robot_time: np.ndarray  # (N,) s
    action: np.ndarray  # (N, 21) the ULC commands
    state: np.ndarray  # (N, 69) observation.state
    meta: dict = field(default_factory=dict)  # the scripted-task sidecar entry, when there is one
    label: dict = field(default_factory=dict)  # the recorder's sidecar entry (task, success, controller)
    base_pos: np.ndarray | None = None  # (N, 3) simulator base position per frame, when recorded
    modes: np.ndarray | None = None  # (N,) recorded ``control.mode`` indices (features.CONTROL_MODES), when recorded

    @property
    def damped(self) -> bool:
        """The safety layer damped the motors during the episode, as its ``control.mode`` column says."""
        from ulc_teleop.recording import features as F

        return self.modes is not None and bool(np.any(self.modes == F.CONTROL_MODES.index("damp")))

    @property
    def frames(self) -> int:
        return len(self.robot_time)


def load_episode(root: Path | str, episode: int) -> RecordedEpisode:
    """Read one episode's commands and states from the dataset's parquet files (no video decoding, no hub).

    Anything unreadable (a truncated ``info.json``, a damaged parquet file or sidecar) is a
    :class:`ReplayError` naming the file, like a dataset that is not ulc_teleop's."""
    import pyarrow as pa

    try:
        return _load_episode(Path(root), episode)
    except (OSError, ValueError, KeyError, TypeError, pa.ArrowException) as error:
        if isinstance(error, ReplayError):
            raise
        raise ReplayError(f"{root} is unreadable ({type(error).__name__}: {error})") from error


def _load_episode(root: Path, episode: int) -> RecordedEpisode:
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from ulc_teleop.recording import features as F
    from ulc_teleop.recording.recorder import latest_commit, read_sidecar
    from ulc_teleop.tasks.runner import read_task_sidecar, trajectory_path

    info_path = root / "meta/info.json"
    if not info_path.is_file():
        raise ReplayError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    info = json.loads(info_path.read_text())
    for key in (F.ACTION, F.STATE, F.ROBOT_TIME):
        if key not in info["features"]:
            raise ReplayError(f"{root} has no {key!r} feature: not recorded by ulc_teleop")
    if list(info["features"][F.ACTION]["names"]) != list(F.ACTION_NAMES):
        raise ReplayError(f"{root}: its action layout differs from this version's ULC command layout")
    if list(info["features"][F.STATE]["names"]) != list(F.STATE_NAMES):
        raise ReplayError(f"{root}: its observation.state layout differs from this version's")
    # Only what the recorder committed: a save in progress, or one a crash interrupted, is not an episode yet.
    manifest = latest_commit(root)
    total = int(info["total_episodes"] if manifest is None else manifest["episodes"])
    if not 0 <= episode < total:
        raise ReplayError(f"{root} holds episodes 0..{total - 1}; there is no episode {episode}")
    columns = ["episode_index", "frame_index", F.ROBOT_TIME, F.ACTION, F.STATE]
    if F.CONTROL_MODE in info["features"]:  # older recordings have none
        columns.append(F.CONTROL_MODE)
    parts = []
    for path in sorted(root.glob("data/*/*.parquet")):
        if manifest is not None and path.relative_to(root).as_posix() not in manifest["files"]:
            continue
        table = pq.read_table(path, columns=columns)
        table = table.filter(pc.equal(table["episode_index"], episode))
        if table.num_rows:
            parts.append(table)
    if not parts:
        raise ReplayError(f"episode {episode} has no frames in {root}/data")
    rows = {name: np.concatenate([np.asarray(part[name].to_pylist(), dtype=np.float64) for part in parts]) for name in columns}
    order = np.argsort(rows["frame_index"], kind="stable")
    robot_time = rows[F.ROBOT_TIME].reshape(len(order), -1)[order, 0]
    if np.any(np.diff(robot_time) <= 0.0):
        raise ReplayError(f"episode {episode}'s robot time goes back (a reset pose while it was recorded): "
                          "no single replay follows it")
    meta = read_task_sidecar(root).get("episodes", {}).get(str(episode), {})
    base_pos = None
    path = trajectory_path(root, episode)
    if path.is_file():
        try:
            with np.load(path) as trajectory:
                if len(trajectory["robot_time"]) == len(robot_time) and np.allclose(trajectory["robot_time"], robot_time, atol=1e-6):
                    base_pos = np.array(trajectory["base_pos"])
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as error:
            raise ReplayError(f"{path} is unreadable ({type(error).__name__}: {error})") from error
    label = read_sidecar(root).get("episodes", {}).get(str(episode), {})
    return RecordedEpisode(index=episode, fps=int(info["fps"]), task=str(label.get("task") or meta.get("task") or ""),
                           robot_time=robot_time, action=rows[F.ACTION][order], state=rows[F.STATE][order],
                           meta=meta, label=label, base_pos=base_pos,
                           modes=rows[F.CONTROL_MODE].reshape(len(order), -1)[order, 0].astype(int) if F.CONTROL_MODE in rows else None)


# ------------------------------------------------------------------------------------------ replaying


@dataclass
class DriftReport:
    root: str
    repo_id: str
    episode: int
    task: str
    controller: str
    recorded_controller: str
    start: str  # "recorded scene" (scripted task start) or "first frame"
    frames: int
    compared: int
    seconds: float
    joint_q_rms: float
    joint_q_rms_worst_frame: float
    joint_q_rms_groups: dict[str, float]
    root_height_rms: float
    root_height_max: float
    base_xy_final: float | None
    base_xy_max: float | None
    replay_tripped: bool
    recorded_tripped: bool
    thresholds: dict[str, float] = field(default_factory=dict)
    exceeded: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.exceeded

    def to_dict(self) -> dict:
        return {**asdict(self), "ok": self.ok}


def command_at(times: np.ndarray, actions: np.ndarray, t: float) -> np.ndarray:
    """The recorded command at robot time ``t``: linear between frames, held beyond the ends."""
    out = np.empty(actions.shape[1])
    for k in range(actions.shape[1]):
        out[k] = np.interp(t, times, actions[:, k])
    return out


def _start_from_frame(robot, recording: RecordedEpisode) -> None:
    """Put the (just reset) robot in the state of the recording's first frame."""
    import mujoco

    from ulc_teleop.recording import features as F
    from ulc_teleop.robots.g1.joints import G1_JOINTS

    model, data = robot.model, robot.data
    first = recording.state[0]
    qpos = [model.joint(name).qposadr[0] for name in G1_JOINTS.names]
    dofs = [model.joint(name).dofadr[0] for name in G1_JOINTS.names]
    data.qpos[qpos] = first[F.Q]
    data.qvel[dofs] = first[F.DQ]
    if recording.base_pos is not None:
        data.qpos[0:2] = recording.base_pos[0, :2]
    data.qpos[2] = first[F.ROOT_HEIGHT]
    quat = first[F.PELVIS_QUAT]
    data.qpos[3:7] = quat / np.linalg.norm(quat)
    data.qvel[0:3] = 0.0
    data.qvel[3:6] = first[F.PELVIS_GYRO]  # free-joint angular velocity is in the body frame, as the gyro
    mujoco.mj_forward(model, data)


def replay_episode(root: Path | str, episode: int, controller: str | None = None, *, repo_id: str = "",
                   scene: str | None = None, max_drift: float = DEFAULT_MAX_DRIFT,
                   max_height_drift: float = DEFAULT_MAX_HEIGHT_DRIFT, max_base_drift: float = DEFAULT_MAX_BASE_DRIFT,
                   log=None) -> DriftReport:
    """Replay episode ``episode`` of the dataset at ``root`` through ``controller`` (default: the one
    that recorded it); returns the drift report."""
    from ulc_teleop.recording import features as F
    from ulc_teleop.robots.g1.joints import ARM_JOINTS, LEG_JOINTS, WAIST_JOINTS
    from ulc_teleop.sim_runner import make_controller
    from ulc_teleop.tasks.runner import SimSession
    from ulc_teleop.tasks.scripted import SceneInit, apply_scene

    recording = load_episode(root, episode)
    meta = recording.meta
    recorded_controller = str((meta.get("controller") or recording.label.get("controller") or {}).get("name", "unknown"))
    if controller is None:
        if recorded_controller not in CONTROLLER_NAMES:
            raise ReplayError(f"episode {episode} was recorded with the {recorded_controller!r} controller, which does "
                              f"not replay; choose one with --controller ({', '.join(CONTROLLER_NAMES)})")
        controller = recorded_controller
    try:
        control = make_controller(controller)
    except (ImportError, OSError, ValueError) as error:
        raise ReplayError(f"cannot build the {controller!r} controller: {error}") from error
    from_scene = bool(meta.get("init")) and meta.get("initial_pose") == "default"
    scene = scene or meta.get("scene") or "flat"
    times = recording.robot_time
    if from_scene:
        init = SceneInit.from_json(meta["init"])
        prepare = lambda robot: apply_scene(robot, init)  # noqa: E731
        offset = 0.0  # the recording started at robot time 0 from this very state
    else:
        prepare = lambda robot: _start_from_frame(robot, recording)  # noqa: E731
        offset = float(times[0])  # replay robot time 0 is the first frame
    ticks = int(round((float(times[-1]) - offset) / CONTROL_DT))
    if ticks < 1:
        raise ReplayError(f"episode {episode} is too short to replay ({recording.frames} frames)")
    if log:
        log(f"replaying episode {episode} ({recording.frames} frames, {ticks * CONTROL_DT:.1f} s) with the {controller} "
            f"controller in the {scene} scene, from the {'recorded scene' if from_scene else 'first frame'}")

    replay_q: list[np.ndarray] = []
    replay_z: list[float] = []
    replay_xy: list[np.ndarray] = []
    replay_t: list[float] = []
    tripped = False
    with SimSession(scene, control) as session:
        session.start(prepare)
        for _ in range(ticks):
            t_next = session.robot.data.time + CONTROL_DT + offset  # recorded clock of the state this tick produces
            step = session.step(command_at(times, recording.action, t_next))
            state = step.state
            tripped |= step.mode == "damp"
            replay_t.append(float(state.time) + offset)
            replay_q.append(np.asarray(state.q))
            replay_z.append(float(state.base_pos[2]))
            replay_xy.append(np.asarray(state.base_pos[:2]))
    replay_t_arr = np.asarray(replay_t)
    # Pair every recorded frame with the replayed tick at the same robot time (both on the 50 Hz grid).
    index = np.clip(np.searchsorted(replay_t_arr, times - 1e-6), 0, len(replay_t_arr) - 1)
    paired = np.abs(replay_t_arr[index] - times) < 0.5 * CONTROL_DT
    if not from_scene:
        paired[0] = False  # the start state itself
    if not paired.any():
        raise ReplayError("no recorded frame lines up with the replay's control ticks")
    rec = recording.state[paired]
    q_err = np.asarray(replay_q)[index[paired]] - rec[:, F.Q]
    z_err = np.asarray(replay_z)[index[paired]] - rec[:, F.ROOT_HEIGHT]
    groups = {"legs": LEG_JOINTS, "waist": WAIST_JOINTS, "arms": ARM_JOINTS}
    base_final = base_max = None
    if recording.base_pos is not None:
        xy_err = np.linalg.norm(np.asarray(replay_xy)[index[paired]] - recording.base_pos[paired, :2], axis=1)
        base_final, base_max = float(xy_err[-1]), float(xy_err.max())
    recorded_tripped = "safety_trip_time" in meta.get("metrics", {}) or recording.damped
    report = DriftReport(
        root=str(root), repo_id=repo_id, episode=episode, task=meta.get("task_name") or recording.task, controller=controller,
        recorded_controller=recorded_controller,
        start="recorded scene" if from_scene else "first frame", frames=recording.frames, compared=int(paired.sum()),
        seconds=round(ticks * CONTROL_DT, 3),
        joint_q_rms=float(np.sqrt(np.mean(q_err**2))),
        joint_q_rms_worst_frame=float(np.sqrt(np.mean(q_err**2, axis=1)).max()),
        joint_q_rms_groups={name: float(np.sqrt(np.mean(q_err[:, idx] ** 2))) for name, idx in groups.items()},
        root_height_rms=float(np.sqrt(np.mean(z_err**2))), root_height_max=float(np.abs(z_err).max()),
        base_xy_final=base_final, base_xy_max=base_max, replay_tripped=bool(tripped), recorded_tripped=recorded_tripped,
        thresholds={"joint_q_rms": max_drift, "root_height_max": max_height_drift, "base_xy_max": max_base_drift},
    )
    if report.joint_q_rms > max_drift:
        report.exceeded.append(f"joint q RMS {report.joint_q_rms:.4f} rad > --max-drift {max_drift} rad")
    if report.root_height_max > max_height_drift:
        report.exceeded.append(f"root height error {report.root_height_max:.4f} m > --max-height-drift {max_height_drift} m")
    if base_max is not None and base_max > max_base_drift:
        report.exceeded.append(f"base position error {base_max:.4f} m > --max-base-drift {max_base_drift} m")
    return report


def format_report(report: DriftReport) -> str:
    groups = ", ".join(f"{name} {value:.4f}" for name, value in report.joint_q_rms_groups.items())
    lines = [
        f"replay of episode {report.episode} ({report.task or 'no task'}) of {report.root}: {report.frames} frames, "
        f"{report.seconds:.1f} s, recorded with {report.recorded_controller}, replayed with {report.controller}, "
        f"from the {report.start}",
        f"joint q drift: RMS {report.joint_q_rms:.4f} rad (worst frame {report.joint_q_rms_worst_frame:.4f} rad; {groups})",
        f"root height drift: RMS {report.root_height_rms:.4f} m, max {report.root_height_max:.4f} m",
        (f"base position drift: final {report.base_xy_final:.4f} m, max {report.base_xy_max:.4f} m"
         if report.base_xy_max is not None else "base position drift: not recorded"),
    ]
    if report.replay_tripped or report.recorded_tripped:
        lines.append(f"safety trip: recorded {'yes' if report.recorded_tripped else 'no'}, "
                     f"replay {'yes' if report.replay_tripped else 'no'}")
    lines.append("result: PASS" if report.ok else "result: FAIL -- " + "; ".join(report.exceeded))
    return "\n".join(lines)


def run(args) -> int:
    """``ulc-teleop replay``."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    def log(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    try:
        report = replay_episode(args.dataset_root, args.episode, args.controller, repo_id=args.repo_id, scene=args.scene,
                                max_drift=args.max_drift, max_height_drift=args.max_height_drift,
                                max_base_drift=args.max_base_drift, log=log)
    except ReplayError as error:
        print(f"ulc-teleop replay: {error}", file=sys.stderr)
        return 2
    print(format_report(report))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(report_json.dumps(report.to_dict()))
    return 0 if report.ok else 1


def add_arguments(parser) -> None:
    parser.add_argument("dataset_root", metavar="DATASET_ROOT", help="the LeRobot dataset directory")
    parser.add_argument("--repo-id", default="local/ulc_teleop", help="the dataset's repo id (a name only; nothing is downloaded)")
    parser.add_argument("--episode", type=int, required=True, metavar="K", help="episode index to replay")
    parser.add_argument("--controller", choices=CONTROLLER_NAMES,
                        help="the controller to replay with (default: the one that recorded the episode)")
    parser.add_argument("--scene", choices=("flat", "tabletop"),
                        help="scene to replay in (default: the scripted task's scene, else flat)")
    parser.add_argument("--max-drift", type=float, default=DEFAULT_MAX_DRIFT, metavar="RAD",
                        help=f"fail above this joint-position RMS drift (default {DEFAULT_MAX_DRIFT} rad)")
    parser.add_argument("--max-height-drift", type=float, default=DEFAULT_MAX_HEIGHT_DRIFT, metavar="M",
                        help=f"fail above this root-height error (default {DEFAULT_MAX_HEIGHT_DRIFT} m)")
    parser.add_argument("--max-base-drift", type=float, default=DEFAULT_MAX_BASE_DRIFT, metavar="M",
                        help=f"fail above this horizontal base-position error, when recorded (default {DEFAULT_MAX_BASE_DRIFT} m)")
    parser.add_argument("--json", metavar="PATH", help="also write the report as JSON")
    parser.add_argument("--view", action="store_true",
                        help="state playback instead: show the recorded states and camera frames in a browser (play/pause, scrubber)")
    parser.add_argument("--port", type=int, default=8081, help="playback server port (with --view)")
    parser.add_argument("--host", default="127.0.0.1", help="playback server address (with --view)")
