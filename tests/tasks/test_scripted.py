"""Scripted tasks: seeded scenes, the task CLI, and recorded episodes with truthful labels that LeRobot reloads."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ulc_teleop.cli import main
from ulc_teleop.robots.scenes import TABLE_HEIGHT
from ulc_teleop.tasks import TASKS, get_task
from ulc_teleop.tasks.scripted import TABLE_EDGE_X, TABLE_FAR_X, TABLE_HALF_Y, box_half

REPO_ID = "local/test_tasks"


def test_task_list_names_the_three_tasks(capsys):
    assert main(["task", "--list"]) == 0
    out = capsys.readouterr().out
    for name in ("push_box", "floor_lift", "handover_twist"):
        assert name in out
    assert set(TASKS) == {"push_box", "floor_lift", "handover_twist"}


def test_unknown_task_and_missing_root_exit_2(capsys, tmp_path):
    assert main(["task", "lift_the_table", "--dataset-root", str(tmp_path / "ds")]) == 2
    assert "unknown task" in capsys.readouterr().err
    assert main(["task", "push_box"]) == 2
    assert "--dataset-root" in capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(TASKS))
def test_scene_randomization_is_seeded_and_plausible(name):
    task = get_task(name)
    first = task.sample(np.random.default_rng([3, 0]))
    again = task.sample(np.random.default_rng([3, 0]))
    other = task.sample(np.random.default_rng([3, 1]))
    assert first.to_json() == again.to_json()
    assert first.to_json() != other.to_json()
    x, y, z, _ = first.objects[task.box]
    half = box_half(task.box)
    if name == "floor_lift":
        assert z == pytest.approx(half[2])  # on the floor, in front of the robot and clear of the table
        assert first.robot[0] < x < TABLE_EDGE_X - half[0]
    else:
        assert z == pytest.approx(TABLE_HEIGHT + half[2])  # resting on the table top
        assert TABLE_EDGE_X + half[0] <= x <= TABLE_FAR_X and abs(y) <= TABLE_HALF_Y
        assert first.robot[0] < TABLE_EDGE_X - 0.15  # the robot starts clear of the table


def test_command_pipeline_is_the_live_operator_path():
    """Palms -> Retargeter -> ULC command (+ velocity, + twist on the torso yaw) -> commands.MAX_RATE rate limiter."""
    from ulc_teleop.controller import commands as C
    from ulc_teleop.retarget import Retargeter
    from ulc_teleop.robots.g1.joints import G1_JOINTS
    from ulc_teleop.tasks.scripted import CommandPipeline, Intent, Observation

    pipeline = CommandPipeline(Retargeter())
    obs = Observation(t=0.0, q=np.array(G1_JOINTS.default), torso=np.zeros(3), base_pos=np.array([0.0, 0.0, 0.76]),
                      base_yaw=0.0, objects={})
    left, right = pipeline.engage(obs)
    step = C.MAX_RATE * 0.02
    command = None
    for _ in range(100):
        command = pipeline.command(Intent(np.array([0.3, 0.0, 0.0]), left, right, 0.4, "test"))
    assert command[C.index("vx")] == pytest.approx(0.3)
    assert command[C.index("torso_yaw")] == pytest.approx(pipeline.last_result.torso[0] + 0.4, abs=1e-6)
    # The first command after a jump moves at most one rate-limited step.
    jumped = pipeline.command(Intent(np.array([-0.3, 0.0, 0.0]), left, right, -0.4, "test"))
    assert np.all(np.abs(jumped - command) <= step + 1e-9)


def test_command_pipeline_sends_only_what_the_controller_takes():
    """As the console does, commands are clamped into the controller's range, the twist's torso yaw included."""
    from ulc_teleop.controller import commands as C
    from ulc_teleop.retarget import Retargeter
    from ulc_teleop.robots.g1.joints import G1_JOINTS
    from ulc_teleop.tasks.scripted import CommandPipeline, Intent, Observation

    pipeline = CommandPipeline(Retargeter(), command_range={"torso_yaw": (-0.2, 0.2), "vx": (-0.1, 0.1)})
    obs = Observation(t=0.0, q=np.array(G1_JOINTS.default), torso=np.zeros(3), base_pos=np.array([0.0, 0.0, 0.76]),
                      base_yaw=0.0, objects={})
    left, right = pipeline.engage(obs)
    for _ in range(100):
        command = pipeline.command(Intent(np.array([0.5, 0.0, 0.0]), left, right, 0.6, "test"))
    assert command[C.index("torso_yaw")] == pytest.approx(0.2)
    assert command[C.index("vx")] == pytest.approx(0.1)


def test_command_pipeline_palm_feedback_takes_the_twist_out():
    """With feedback, a robot that realises the IK's posture plus the twist leaves no correction; one that does not twist does."""
    from scipy.spatial.transform import Rotation

    from ulc_teleop.controller import commands as C
    from ulc_teleop.retarget import Retargeter
    from ulc_teleop.robots.g1.joints import G1_JOINTS
    from ulc_teleop.tasks.scripted import CommandPipeline, Intent, Observation

    def observe(q, pelvis: np.ndarray) -> Observation:
        quat = np.roll(Rotation.from_matrix(pelvis[:3, :3]).as_quat(), 1)
        return Observation(t=0.0, q=q, torso=np.zeros(3), base_pos=np.zeros(3), base_yaw=0.0, objects={}, pelvis_quat=quat)

    def run(twists: bool) -> np.ndarray:
        pipeline = CommandPipeline(Retargeter(), command_range={"torso_yaw": (-1.0, 1.0)})
        pipeline.enable_palm_feedback()
        ik = pipeline.retargeter
        obs = observe(np.array(G1_JOINTS.default), np.eye(4))
        left, right = pipeline.engage(obs)
        for _ in range(60):
            command = pipeline.command(Intent(np.zeros(3), left, right, 0.4, "twist"), obs)
            q = ik.joint_positions()  # the robot: the IK's joints, with or without the commanded twist of the waist
            if twists:
                q[G1_JOINTS.index["waist_yaw_joint"]] = command[C.index("torso_yaw")]
            obs = observe(q, ik.pelvis_pose())
        return pipeline.last_result.correction

    assert np.abs(run(twists=True)).max() < 0.01
    assert np.linalg.norm(run(twists=False), axis=1).min() > 0.05  # the twist it left out: the IK makes up for it


def test_command_pipeline_holds_the_palm_feedback_while_walking():
    from scipy.spatial.transform import Rotation

    from ulc_teleop.retarget import Retargeter
    from ulc_teleop.robots.g1.joints import G1_JOINTS
    from ulc_teleop.tasks.scripted import CommandPipeline, Intent, Observation

    pipeline = CommandPipeline(Retargeter())
    pipeline.enable_palm_feedback()
    q = np.array(G1_JOINTS.default)
    q[G1_JOINTS.index["left_elbow_joint"]] += 0.3  # the real arm is not where the IK puts it
    quat = np.roll(Rotation.from_matrix(np.eye(3)).as_quat(), 1)
    obs = Observation(t=0.0, q=q, torso=np.zeros(3), base_pos=np.zeros(3), base_yaw=0.0, objects={}, pelvis_quat=quat)
    left, right = pipeline.engage(Observation(t=0.0, q=np.array(G1_JOINTS.default), torso=np.zeros(3),
                                              base_pos=np.zeros(3), base_yaw=0.0, objects={}))
    for _ in range(30):
        pipeline.command(Intent(np.array([0.3, 0.0, 0.0]), left, right, 0.0, "walk"), obs)
    np.testing.assert_array_equal(pipeline.last_result.correction, np.zeros((2, 3)))
    for _ in range(30):
        pipeline.command(Intent(np.zeros(3), left, right, 0.0, "stand"), obs)
    assert np.linalg.norm(pipeline.last_result.correction[0]) > 0.01


def _labels(root):
    from ulc_teleop.recording.recorder import read_sidecar
    from ulc_teleop.tasks.runner import read_task_sidecar

    return read_sidecar(root)["episodes"]["0"], read_task_sidecar(root)["episodes"]["0"]


def _reload(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(REPO_ID, root=root)
    assert dataset.num_episodes == 1
    frame = dataset[dataset.num_frames - 1]
    assert frame["observation.images.head_left"].shape == (3, 48, 64)
    assert frame["action"].shape == (21,)
    return dataset, frame


@pytest.mark.timeout(120)
def test_oracle_push_box_is_labelled_success_and_reloads(tmp_path, capsys, monkeypatch):
    """The validation oracle (an ideal command tracker) pushes the box: the scene says success and the label agrees."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    root = tmp_path / "ds"
    assert main(["task", "push_box", "--episodes", "1", "--dataset-root", str(root), "--repo-id", REPO_ID,
                 "--seed", "0", "--controller", "oracle", "--image-size", "64x48"]) == 0
    assert "1/1 successful" in capsys.readouterr().out
    label, meta = _labels(root)
    assert label["success"] is True and meta["success"] is True
    assert meta["metrics"]["box_displacement"] >= get_task("push_box").SUCCESS_DISPLACEMENT
    dataset, frame = _reload(root)
    assert frame["task"] == get_task("push_box").description
    assert dataset.num_frames == label["frames"] == meta["frames"]
    # The robot walked to the table: the recorded velocity command was used, then zeroed for the push.
    actions = np.asarray(dataset.hf_dataset.with_format("numpy")["action"])
    assert actions[:, 0].max() > 0.2 and abs(actions[-1, 0]) < 1e-6


@pytest.mark.timeout(120)
def test_baseline_attempt_is_recorded_with_a_truthful_failure_label(tmp_path, capsys, monkeypatch):
    """A cut-short baseline episode fails; it is recorded anyway, labelled failure, with the scene measurement."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    root = tmp_path / "ds"
    summary = tmp_path / "summary.json"
    assert main(["task", "push_box", "--episodes", "1", "--dataset-root", str(root), "--repo-id", REPO_ID,
                 "--seed", "1", "--max-seconds", "3", "--controller", "baseline", "--image-size", "64x48",
                 "--json", str(summary)]) == 0
    assert "0/1 successful" in capsys.readouterr().out
    label, meta = _labels(root)
    assert label["success"] is False and meta["success"] is False
    assert meta["metrics"]["box_displacement"] < get_task("push_box").SUCCESS_DISPLACEMENT  # the label is what the scene says
    assert label["controller"]["name"] == "baseline" and meta["seed"] == [1, 0]
    dataset, _ = _reload(root)
    assert dataset.num_frames == 90  # 3 s at 30 fps
    run = json.loads(summary.read_text())
    assert run["successes"] == 0 and run["episodes_per_hour"] > 0
