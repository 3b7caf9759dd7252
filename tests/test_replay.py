"""Command replay: re-running a recorded episode's commands reproduces it (deterministic sim), and the gate trips."""

from __future__ import annotations

import json
import shutil

import pytest

from ulc_teleop.cli import main

REPO_ID = "local/test_replay"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One short baseline push_box episode (walking toward the table), 64x48 images."""
    from ulc_teleop.tasks.runner import run_task

    root = tmp_path_factory.mktemp("replay") / "ds"
    run_task("push_box", 1, root, REPO_ID, seed=0, controller="baseline", image_size=(64, 48), max_seconds=4.0, log=lambda _: None)
    return root


@pytest.mark.timeout(120)
def test_replay_with_the_recording_controller_has_small_drift(recorded, tmp_path, capsys):
    report_path = tmp_path / "replay.json"
    assert main(["replay", str(recorded), "--repo-id", REPO_ID, "--episode", "0", "--json", str(report_path)]) == 0
    out = capsys.readouterr().out
    assert "result: PASS" in out and "from the recorded scene" in out
    report = json.loads(report_path.read_text())
    assert report["compared"] == report["frames"] == 120
    # Same start, same controller, deterministic sim: only float32 commands and 30 -> 50 Hz interpolation differ.
    assert report["joint_q_rms"] < 2e-3
    assert report["root_height_max"] < 2e-3
    assert report["base_xy_max"] is not None and report["base_xy_max"] < 5e-3


def test_replay_exits_1_when_drift_exceeds_the_threshold(recorded, capsys):
    assert main(["replay", str(recorded), "--repo-id", REPO_ID, "--episode", "0", "--max-drift", "1e-9"]) == 1
    assert "result: FAIL" in capsys.readouterr().out


def test_replay_without_task_metadata_starts_from_the_first_frame(recorded, tmp_path, capsys):
    copy = tmp_path / "ds"
    shutil.copytree(recorded, copy)
    (copy / "meta/ulc_teleop_tasks.json").unlink()
    assert main(["replay", str(copy), "--repo-id", REPO_ID, "--episode", "0", "--scene", "tabletop"]) == 0
    out = capsys.readouterr().out
    assert "from the first frame" in out and "result: PASS" in out


def test_replay_of_a_missing_episode_exits_2(recorded, capsys):
    assert main(["replay", str(recorded), "--repo-id", REPO_ID, "--episode", "5"]) == 2
    assert "no episode 5" in capsys.readouterr().err
