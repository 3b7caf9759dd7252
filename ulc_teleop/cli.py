"""The ``ulc-teleop`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import time
from pathlib import Path

from ulc_teleop.controller.base import CONTROLLER_NAMES
from ulc_teleop.controller.training.config import ACTOR_AVERAGE_HORIZON_STEPS, ACTOR_WEIGHTS, SYMMETRY_MODES, SymmetryCfg

NOT_BUILT_EXIT = 2


def _cmd_model_export(args) -> int:
    from ulc_teleop.robots.g1.export import export_model

    for path in export_model(Path(args.dir), collision=args.collision):
        print(path)
    return 0


def _cmd_sim(args) -> int:
    try:
        xr = _console_options(args)
    except ValueError as error:
        print(f"ulc-teleop sim: {error}", file=sys.stderr)
        return 2
    if not args.headless:
        from ulc_teleop.ui.console import run as run_console

        return run_console(port=args.port, host=args.host, controller=args.controller, scene=args.scene,
                           connect=args.connect, listen=args.listen, record_repo_id=args.record, dataset_root=args.dataset_root,
                           xr=xr)
    from ulc_teleop.sim_runner import run_headless

    return run_headless(seconds=args.seconds, scene=args.scene, controller=args.controller, realtime=args.realtime,
                        connect=args.connect, listen=args.listen)


def _stand_seconds(text: str) -> float:
    from ulc_teleop.robots.unitree.backend import MIN_STAND_SECONDS

    seconds = float(text)
    if not (seconds >= MIN_STAND_SECONDS and seconds < float("inf")):
        raise argparse.ArgumentTypeError(f"at least {MIN_STAND_SECONDS:.1f} s, not {text}")
    return seconds


def _non_negative_seconds(text: str) -> float:
    seconds = float(text)
    if not 0.0 <= seconds < float("inf"):
        raise argparse.ArgumentTypeError(f"seconds from 0 up, not {text}")
    return seconds


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a whole number, not {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"at least 1, not {value}")
    return value


def _writable_paths(*paths: str | None) -> str | None:
    """Why a report could not be written to one of ``paths`` (None: all can), checked before a long run."""
    for path in filter(None, paths):
        target = Path(path)
        if target.is_dir():
            return f"{path} is a directory"
        parent = target.parent if str(target.parent) else Path(".")
        if not parent.is_dir():
            return f"{parent} does not exist"
        if not os.access(parent, os.W_OK) or (target.exists() and not os.access(target, os.W_OK)):
            return f"{path} is not writable"
    return None


def _console_options(args):
    """Where to serve the VR headset's page beside the console (``--xr``), or None; ValueError for
    console options that cannot hold, such as any of them with ``--headless``."""
    if args.headless and (args.record or args.dataset_root):
        raise ValueError("--record and --dataset-root record through the console: with --headless, "
                         "run `ulc-teleop record` on the bus beside it")
    if not args.xr:
        if args.xr_cert or args.xr_key or args.xr_port is not None:
            raise ValueError("--xr-port, --xr-cert and --xr-key go with --xr")
        return None
    if args.headless:
        raise ValueError("--xr serves the VR page beside the console: not with --headless")
    from ulc_teleop.ui.xr import XrOptions

    default_port = args.port + 1 if args.port else 0  # the console on any free port: the VR page too
    return XrOptions(port=args.xr_port if args.xr_port is not None else default_port, certfile=args.xr_cert,
                     keyfile=args.xr_key)


def _cmd_eval(args) -> int:
    import functools

    from ulc_teleop.evaluation.harness import evaluate, stderr_log
    from ulc_teleop.evaluation.report import write_json, write_markdown, write_plot
    from ulc_teleop.sim_runner import make_controller

    try:
        make_controller(args.controller, args.policy, args.trained_ranges)
    except (ImportError, OSError, ValueError) as exc:
        print(f"ulc-teleop eval: cannot build the {args.controller!r} controller: {exc}", file=sys.stderr)
        return NOT_BUILT_EXIT
    unwritable = _writable_paths(args.json, args.markdown, args.plot)
    if unwritable is not None:
        print(f"ulc-teleop eval: {unwritable}", file=sys.stderr)
        return 2
    factory = functools.partial(make_controller, args.controller, args.policy, args.trained_ranges)
    result = evaluate(factory, args.scenario, args.profile,
                      reach=not args.no_reach, log=stderr_log, workers=args.workers,
                      envs=args.envs, steps=args.steps, seeds=args.seeds)
    print(write_json(result, args.json))
    if args.markdown:
        print(write_markdown(result, args.markdown))
    if args.plot:
        print(write_plot(result, args.plot))
    return 0


def _cmd_model_policy(args) -> int:
    import torch

    from ulc_teleop.controller.training.trainer import Trainer, saved_symmetry
    from ulc_teleop.controller.ulc_policy import POLICY_DIR

    run_dir = Path(args.run_dir)
    profile = torch.load(run_dir / "checkpoint.pt", weights_only=False, map_location="cpu")["profile"]
    trainer = Trainer(run_dir, profile=profile, num_envs=2, nthread=1, symmetry=saved_symmetry(run_dir / "checkpoint.pt"))
    trainer.load()
    out = trainer.export(Path(args.out) if args.out else POLICY_DIR, args.name, weights=args.weights,
                         mirror_average=not args.no_mirror_average)
    print(out)
    return 0


def _cmd_train(args) -> int:
    import torch

    from ulc_teleop.controller.training.trainer import train

    torch.set_num_threads(args.torch_threads)
    trainer = train(Path(args.run_dir), args.minutes, args.profile, args.resume, args.num_envs, args.distill_iterations,
                    symmetry=None if args.symmetry is None else SymmetryCfg(args.symmetry, args.mirror_loss_coeff),
                    kickstart_at=args.kickstart_at, kickstart_teacher=args.kickstart_teacher,
                    kickstart_settings={field: value for field, value in (("weight", args.kickstart_weight),
                                        ("min_speed", args.kickstart_min_speed), ("height_sigma", args.kickstart_height_sigma))
                                        if value is not None},
                    exploration_std=args.exploration_std, recentre_arms=args.recentre_arm_actions,
                    actor_from=args.actor_from, actor_weights=args.actor_weights, note=args.note)
    if args.export:
        print(f"exported {trainer.export()}")
    return 0


def _cmd_record(args) -> int:
    import os

    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # before huggingface_hub is imported: local datasets only
    from ulc_teleop.recording.recorder import run_record

    return run_record(args)


def _cmd_dataset_check(args) -> int:
    import os

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from ulc_teleop.recording.check import run

    return run(args)


def _cmd_dataset_recover(args) -> int:
    from ulc_teleop.recording.recorder import RecordingError, recover_dataset

    try:
        actions = recover_dataset(Path(args.path))
    except RecordingError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print("\n".join(actions) if actions else f"{args.path} is at its last saved episode: nothing to recover")
    return 0


def _cmd_task(args) -> int:
    from ulc_teleop.tasks.runner import run_cli

    return run_cli(args)


def _cmd_replay(args) -> int:
    if args.view:
        from ulc_teleop.ui.playback import serve

        return serve(Path(args.dataset_root), args.repo_id, args.episode, args.host, args.port)
    from ulc_teleop.replay import run

    return run(args)


def _cmd_episode(args) -> int:
    """Publish one episode-control message (start, stop, discard, mark_success, mark_failure) on the bus."""
    import time

    from ulc_teleop.transport import messages as M
    from ulc_teleop.transport.bus import Bus

    with Bus(connect=args.connect, listen=[], robot=args.robot) as bus:
        time.sleep(args.settle)  # let the session reach its peers before the one-shot message
        bus.publish("episode", M.EpisodeControl(action=args.action, stamp=time.time(), task=args.task))
        time.sleep(0.2)
    print(f"sent episode {args.action}" + (f" ({args.task})" if args.task else ""))
    return 0


def _cmd_real(args) -> int:
    from ulc_teleop.robots.unitree.backend import DdsConfig, StandUpAborted, UnitreeG1, move_to_default
    from ulc_teleop.sim_runner import make_controller

    def interrupt(signum, _frame):  # so that every finally below runs and the motors end damping
        raise KeyboardInterrupt(signal.Signals(signum).name)

    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, interrupt)
    try:  # everything that can fail does so before the robot moves
        controller = make_controller(args.controller, trained_ranges=True)
    except (ImportError, OSError, ValueError) as error:
        print(f"ulc-teleop real: cannot build the {args.controller!r} controller: {error}", file=sys.stderr)
        return 2
    robot, cameras = UnitreeG1(DdsConfig(interface=args.interface, domain_id=args.domain)), None
    try:
        xr = _console_options(args)
        cameras = _open_head_camera(args)
        robot.connect()
    except (ConnectionError, ValueError) as error:
        if cameras is not None:
            cameras.close()
        print(f"ulc-teleop real: {error}", file=sys.stderr)
        return 1

    def stand_up(node) -> None:  # last, when everything else is built: the robot node takes over right after it
        print(f"connected; moving to the default pose over {args.stand_seconds:.1f} s "
              "(L2 + B on the remote or an e-stop on the bus stops it)", flush=True)
        move_to_default(robot, args.stand_seconds, estop_requested=node.estop_requested)

    try:
        if not args.headless:
            from ulc_teleop.ui.console import run as run_console

            return run_console(port=args.port, host=args.host, controller=controller, connect=args.connect,
                               listen=args.listen, record_repo_id=args.record, dataset_root=args.dataset_root, robot=robot,
                               cameras=cameras, xr=xr, before_node=stand_up)
        from ulc_teleop.app.camera_node import CameraNode
        from ulc_teleop.app.robot_node import NodeConfig, RobotNode
        from ulc_teleop.transport.bus import Bus

        with Bus(connect=args.connect, listen=args.listen) as bus:
            node = RobotNode(bus, robot, controller, NodeConfig(camera_fps=0.0))
            camera_node = CameraNode(bus, cameras).start() if cameras is not None else None
            try:
                stand_up(node)
                node.loop.restart()  # from the robot as it stands now
                print("robot node on the bus; Ctrl-C damps the motors and stops", flush=True)
                with contextlib.suppress(KeyboardInterrupt):
                    node.run(realtime=False)  # the backend paces each tick on the robot's clock
            finally:
                node.close()
                if camera_node is not None:
                    camera_node.close()
        return 0
    except StandUpAborted as error:
        print(f"ulc-teleop real: {error}", file=sys.stderr)
        return 1
    finally:
        if cameras is not None:
            cameras.close()
        robot.disconnect()


def _open_head_camera(args):
    """The robot's head camera from ``--camera``, opened (None without it); raises ConnectionError
    or ValueError with what is wrong."""
    if args.camera is None:
        if args.camera_right is not None:
            raise ValueError("--camera-right needs --camera (the left eye)")
        return None
    from ulc_teleop.recording.recorder import parse_size
    from ulc_teleop.robots.head_camera import CameraSpec, HeadCamera

    resolution = parse_size(args.camera_resolution) if args.camera_resolution else None
    return HeadCamera(CameraSpec(args.camera, right_source=args.camera_right, resolution=resolution)).open()


def _cmd_head_camera(args) -> int:
    from ulc_teleop.app.camera_node import CameraNode
    from ulc_teleop.recording.recorder import parse_size
    from ulc_teleop.transport.bus import Bus

    try:
        if args.fps <= 0:
            raise ValueError(f"--fps must be positive, got {args.fps:g}")
        size = parse_size(args.size)
        cameras = _open_head_camera(args)
    except (ConnectionError, ValueError) as error:
        print(f"ulc-teleop head-camera: {error}", file=sys.stderr)
        return 1
    with Bus(connect=args.connect, listen=args.listen) as bus:
        node = CameraNode(bus, cameras, fps=args.fps, size=size).start()
        print(f"head camera {args.camera} on the bus at {args.fps:g} fps, {size[0]}x{size[1]} an eye "
              "(frames are published while the robot node's state arrives); Ctrl-C stops", flush=True)
        try:
            with contextlib.suppress(KeyboardInterrupt):
                deadline = None if args.seconds is None else time.monotonic() + args.seconds
                while cameras.running and (deadline is None or time.monotonic() < deadline):
                    time.sleep(0.1)
        finally:
            node.close()
        print(f"{node.published} stereo frames published, {node.unstamped} read while no robot state arrived", flush=True)
    if cameras.error is not None:
        print(f"ulc-teleop head-camera: {cameras.error}", file=sys.stderr)
        return 1
    return 0


def _cmd_dds_sim(args) -> int:
    from ulc_teleop.robots.mujoco_backend import MujocoG1
    from ulc_teleop.robots.unitree.backend import DdsConfig
    from ulc_teleop.robots.unitree.sim_bridge import SimBridge

    sim = MujocoG1(realtime=True)
    sim.connect()
    with SimBridge(sim, DdsConfig(interface=args.interface, domain_id=args.domain)) as bridge:
        print(f"simulated G1 on DDS domain {args.domain}, interface {args.interface}; Ctrl-C stops", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            bridge.wait(args.seconds)
        print(f"{bridge.applied} commands applied, {bridge.rejected} rejected (CRC)", flush=True)
    sim.disconnect()
    return 0


def _add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", action="append", help="zenoh endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable)")
    parser.add_argument("--listen", action="append", help="zenoh endpoint to listen on (default: loopback only)")


def _add_console_arguments(parser: argparse.ArgumentParser) -> None:
    """Where the console serves, which bus endpoints it joins, and its recorder (``sim`` and ``real``)."""
    parser.add_argument("--port", type=int, default=8080)
    parser.add_argument("--host", default="127.0.0.1")
    _add_bus_arguments(parser)
    parser.add_argument("--record", metavar="REPO_ID", help="record episodes from the console's Recording panel into this LeRobot dataset")
    parser.add_argument("--dataset-root", help="dataset directory for --record (default datasets/<repo-id>)")
    parser.add_argument("--xr", action="store_true", help="also serve the VR headset's page (WebXR), on --xr-port")
    parser.add_argument("--xr-port", type=int, help="port of the VR page (default: --port + 1)")
    parser.add_argument("--xr-cert", help="TLS certificate (PEM) for the VR page: a headset on another machine needs https")
    parser.add_argument("--xr-key", help="the certificate's private key (PEM), if not in --xr-cert")


def _add_camera_arguments(parser: argparse.ArgumentParser, required: bool) -> None:
    """Which head camera to open (``real`` and ``head-camera``)."""
    parser.add_argument("--camera", required=required,
                        help="the head camera: a side-by-side stereo device (/dev/video0, or its index), "
                             "stream URL or video file; the left eye's alone with --camera-right")
    parser.add_argument("--camera-right", help="the right eye's camera, when the eyes are two devices")
    parser.add_argument("--camera-resolution", help="capture mode to ask a camera device for (MJPG), e.g. 1280x480: a side-by-side "
                                                    "camera's whole frame, or each of two cameras' own; a camera that delivers another is refused")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ulc-teleop", description="Teleoperate a Unitree G1 with the ULC controller and record LeRobot datasets.")
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("sim", help="run the simulated G1 (browser console, or --headless)")
    sim.add_argument("--headless", action="store_true", help="no UI: run the sim and print a status line per second")
    sim.add_argument("--seconds", type=float, default=10.0, help="headless run length in sim seconds")
    sim.add_argument("--scene", default="flat", choices=("flat", "tabletop"))
    sim.add_argument("--controller", default="ulc", choices=CONTROLLER_NAMES)
    sim.add_argument("--realtime", action="store_true", help="pace the headless sim to wall-clock time")
    _add_console_arguments(sim)
    sim.set_defaults(func=_cmd_sim)

    model = sub.add_parser("model", help="the generated G1 model files")
    model_sub = model.add_subparsers(dest="model_command", required=True)
    export = model_sub.add_parser("export", help="write g1.xml (MJCF) and g1.urdf into DIR")
    export.add_argument("dir")
    export.add_argument("--collision", default="full", choices=("training", "full"))
    export.set_defaults(func=_cmd_model_export)
    policy = model_sub.add_parser("policy", help="export a training run's current actor as ONNX + metadata")
    policy.add_argument("--run-dir", default="training_runs/ulc_cpu_v2")
    policy.add_argument("--out", help="directory (default: the package's shipped policies)")
    policy.add_argument("--name", help="file stem (default: ulc_g1_<timestamp>)")
    policy.add_argument("--weights", default=ACTOR_WEIGHTS[0], choices=ACTOR_WEIGHTS,
                        help=f"the running average of the actor's weights (default; a time constant of "
                             f"{ACTOR_AVERAGE_HORIZON_STEPS / 1e6:g} M env steps) or the weights PPO last updated "
                             "(early in a run, while the policy still improves fast)")
    policy.add_argument("--no-mirror-average", action="store_true",
                        help="export the actor as trained, not averaged with its mirror image (the default: "
                             "exactly left-right symmetric)")
    policy.set_defaults(func=_cmd_model_policy)

    ev = sub.add_parser("eval", help="evaluate a controller's tracking accuracy (the ULC paper's table)")
    ev.add_argument("--controller", default="baseline", choices=CONTROLLER_NAMES)
    ev.add_argument("--scenario", default="all", choices=("whole", "edge", "loaded", "mutation", "all"))
    ev.add_argument("--profile", default="quick", choices=("quick", "default", "paper"))
    ev.add_argument("--json", required=True, metavar="PATH", help="write the result as JSON here")
    ev.add_argument("--markdown", metavar="PATH", help="also write a Markdown table")
    ev.add_argument("--plot", metavar="PATH", help="also write a PNG bar plot")
    ev.add_argument("--envs", type=_positive_int, help="override the profile's parallel envs")
    ev.add_argument("--steps", type=_positive_int, help="override the profile's control steps per seed")
    ev.add_argument("--seeds", type=_positive_int, help="override the profile's number of seeds")
    ev.add_argument("--workers", type=_positive_int, default=1, help="run (scenario, seed) jobs in this many processes")
    ev.add_argument("--no-reach", action="store_true", help="skip the reachable-range sweep")
    ev.add_argument("--policy", metavar="ONNX", help="ULC policy file (default: the newest shipped policy)")
    ev.add_argument("--trained-ranges", action="store_true",
                    help="ULC: sample commands only inside the ranges the policy was trained on (its metadata)")
    ev.set_defaults(func=_cmd_eval)

    train = sub.add_parser("train", help="train the ULC policy (DAgger warm start, then PPO); checkpoints and resumes")
    train.add_argument("--profile", default="cpu", choices=("cpu", "paper"))
    train.add_argument("--run-dir", default="training_runs/ulc_cpu_v2")
    train.add_argument("--minutes", type=float, default=60.0, help="wall-clock budget for this invocation")
    train.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoint.pt")
    train.add_argument("--num-envs", type=int, default=None)
    train.add_argument("--distill-iterations", type=int, default=200)
    train.add_argument("--torch-threads", type=int, default=2)
    train.add_argument("--symmetry", default=None, choices=SYMMETRY_MODES,
                       help="left-right mirror symmetry in PPO: mirrored mini-batch copies (augment), a mirror loss on "
                            "the actor, or the actor averaged with its mirror image (mirror-average, what ships); "
                            "default: off, or on resume what the checkpoint was trained with")
    train.add_argument("--mirror-loss-coeff", type=float, default=SymmetryCfg.mirror_loss_coeff,
                       help="weight of the mirror loss (--symmetry mirror-loss)")
    train.add_argument("--export", action="store_true", help="export the policy into the package when done")
    train.add_argument("--kickstart-at", type=int, default=None, metavar="N",
                       help="on resume, move the imitation weight's anneal to PPO update N (0: full weight again; "
                            "KickstartCfg.decay_iterations or more: off)")
    train.add_argument("--kickstart-teacher", default="distilled", choices=("distilled", "holosoma"),
                       help="whose leg and waist actions the kickstart term imitates: the frozen distilled actor's, "
                            "or the published holosoma policy's in the states PPO visits")
    train.add_argument("--kickstart-weight", type=float, default=None, metavar="W",
                       help="on resume, the imitation weight at the anneal's start (KickstartCfg.weight; kept in the checkpoint)")
    train.add_argument("--kickstart-min-speed", type=float, default=None, metavar="V",
                       help="on resume, imitate only samples commanded to walk at V m/s or more (walking guidance)")
    train.add_argument("--kickstart-height-sigma", type=float, default=None, metavar="S",
                       help="on resume, imitate samples commanded S m off the default height less (exp(-dh^2/S^2))")
    train.add_argument("--exploration-std", type=float, nargs=2, default=None, metavar=("LEGS", "ARMS"),
                       help="on resume, set the action noise (std in action units) of legs and waist, and of the arms "
                            "(the cpu profile holds arms and waist at or under config.CPU_RESIDUAL_STD_MAX, legs under CPU_LEG_STD_MAX)")
    train.add_argument("--recentre-arm-actions", action="store_true",
                       help="on resume, move the residual arm actions' steady bias out of the actor, keeping what it computes "
                            "(training/recentre.py; the shift is logged)")
    train.add_argument("--actor-from", type=Path, default=None, metavar="CHECKPOINT",
                       help="on --resume, go on from this checkpoint's actor (a policy soup of the run, say); the rest stays the run's")
    train.add_argument("--actor-weights", default=ACTOR_WEIGHTS[0], choices=ACTOR_WEIGHTS,
                       help="which of --actor-from's weights: its running average (default) or its last PPO weights")
    train.add_argument("--note", default=None, help="why this invocation changes the run: logged as an `intervention` line")
    train.set_defaults(func=_cmd_train)

    from ulc_teleop.recording.check import add_arguments as add_check_arguments
    from ulc_teleop.recording.recorder import add_record_arguments

    record = sub.add_parser("record", help="record LeRobot episodes from the bus (foreground, until Ctrl-C)")
    add_record_arguments(record)
    record.set_defaults(func=_cmd_record)

    episode = sub.add_parser("episode", help="episode control from the shell: start, stop, discard, mark success/failure")
    episode.add_argument("action", choices=("start", "stop", "discard", "mark_success", "mark_failure"))
    episode.add_argument("--task", help="task text for a started episode")
    episode.add_argument("--connect", action="append", required=True,
                         help="the recorder's zenoh endpoint, e.g. tcp/127.0.0.1:7447 (start sim/record with --listen on it)")
    episode.add_argument("--robot", default="g1")
    episode.add_argument("--settle", type=_non_negative_seconds, default=1.0, help="seconds to wait for the connection before sending")
    episode.set_defaults(func=_cmd_episode)

    dataset = sub.add_parser("dataset", help="inspect recorded LeRobot datasets")
    dataset_sub = dataset.add_subparsers(dest="dataset_command", required=True)
    check = dataset_sub.add_parser("check", help="load a dataset, decode its frames, report episodes and recording problems")
    add_check_arguments(check)
    check.set_defaults(func=_cmd_dataset_check)
    recover = dataset_sub.add_parser("recover", help="roll a dataset whose save was interrupted back to its last saved episode")
    recover.add_argument("path")
    recover.set_defaults(func=_cmd_dataset_recover)

    from ulc_teleop.replay import add_arguments as add_replay_arguments
    from ulc_teleop.tasks.runner import add_arguments as add_task_arguments

    task = sub.add_parser("task", help="run headless scripted tasks in the sim and record them as LeRobot episodes")
    add_task_arguments(task)
    task.set_defaults(func=_cmd_task)

    replay = sub.add_parser("replay", help="re-execute a recorded episode's commands in the sim and report tracking drift")
    add_replay_arguments(replay)
    replay.set_defaults(func=_cmd_replay)

    real = sub.add_parser("real", help="drive the real G1 over Unitree DDS (browser console, or --headless)")
    real.add_argument("--interface", required=True, help="network interface on the robot's network (lo: a `dds-sim` stand-in here)")
    real.add_argument("--domain", type=int, default=0, help="DDS domain id (the robot's: 0)")
    real.add_argument("--controller", default="ulc", choices=CONTROLLER_NAMES)
    real.add_argument("--stand-seconds", type=_stand_seconds, default=3.0,
                      help="time to move from the current pose to the default one (at least 1 s)")
    real.add_argument("--headless", action="store_true", help="no UI: the robot node on the bus until Ctrl-C")
    _add_camera_arguments(real, required=False)
    _add_console_arguments(real)
    real.set_defaults(func=_cmd_real)

    head_camera = sub.add_parser("head-camera", help="publish the real robot's stereo head camera on the bus, where it is "
                                                     "plugged in (until Ctrl-C)")
    _add_camera_arguments(head_camera, required=True)
    head_camera.add_argument("--fps", type=float, default=15.0, help="stereo pairs a second to publish")
    head_camera.add_argument("--size", default="320x240", help="each eye's image as published, WxH")
    _add_bus_arguments(head_camera)
    head_camera.add_argument("--seconds", type=float, default=None, help="stop after this long (default: Ctrl-C)")
    head_camera.set_defaults(func=_cmd_head_camera)

    dds_sim = sub.add_parser("dds-sim", help="the simulated G1 behind Unitree DDS topics, a stand-in for the robot (until Ctrl-C)")
    dds_sim.add_argument("--interface", default="lo")
    dds_sim.add_argument("--domain", type=int, default=0)
    dds_sim.add_argument("--seconds", type=float, default=None, help="stop after this long (default: Ctrl-C)")
    dds_sim.set_defaults(func=_cmd_dds_sim)
    return parser


def main(argv: list[str] | None = None) -> int:
    from ulc_teleop.transport.bus import BusError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except BusError as error:  # every command that opens the bus: a bad --connect / --listen
        print(f"ulc-teleop {args.command}: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
