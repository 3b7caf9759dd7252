"""``ulc-teleop dataset check``: a good dataset passes, quality problems are reported, corruption fails."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest
from test_recorder import REPO_ID, SIZE, VCODEC, _arrow_cache_in_tmp, make_image, make_state  # noqa: F401 (fixture)

from ulc_teleop import cli
from ulc_teleop.recording.check import check_dataset, format_report
from ulc_teleop.recording.recorder import Recorder


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """Episode 0 clean (6 frames); episode 1 (8 frames) with a 3-slot robot-time gap after frame 3,
    a repeated camera frame (5 -> 6, same capture time), a frozen one (6 -> 7, new capture time)
    and its last two frames damped by the safety layer."""
    root = tmp_path_factory.mktemp("check") / "ds"
    rng = np.random.default_rng(0)
    with Recorder(root, REPO_ID, fps=30, image_size=SIZE, vcodec=VCODEC, controller_info={"name": "ulc", "policy_version": "v1"}) as recorder:
        recorder.start_episode("clean")
        for i in range(6):
            recorder.add_frame(make_state(i, rng, time_s=i / 30), make_image(i), make_image(i, 1), 0.02)
        recorder.mark(True)
        recorder.save_episode()

        recorder.start_episode("flawed")
        slot, previous_camera_time = 0, None
        for i in range(8):
            slot += 4 if i == 4 else 1  # frames 3 -> 4 skip three slots
            t = slot / 30
            image_frame, camera_time = i, t
            if i == 6:
                image_frame, camera_time = 5, previous_camera_time  # the same camera frame again
            if i == 7:
                image_frame = 5  # identical pixels, later capture: frozen
            left, right = make_image(image_frame), make_image(image_frame, 1)
            recorder.add_frame(make_state(100 + i, rng, time_s=t, mode="damp" if i >= 6 else "run"), left, right, None,
                               camera_times=(camera_time, camera_time))
            previous_camera_time = camera_time
        recorder.mark(False)
        recorder.save_episode()
    return root


def copy_of(recorded: Path, tmp_path: Path) -> Path:
    root = tmp_path / "ds"
    shutil.copytree(recorded, root)
    return root


def test_good_dataset_report(recorded):
    report = check_dataset(recorded, REPO_ID)
    assert report.ok, report.errors
    assert (report.fps, report.total_frames, report.robot_type) == (30, 14, "unitree_g1_29dof")
    assert report.controller == {"name": "ulc", "policy_version": "v1"}
    clean, flawed = report.episodes
    assert (clean.length, clean.success, clean.task) == (6, True, "clean")
    assert (flawed.length, flawed.success, flawed.task) == (8, False, "flawed")
    assert clean.dropped_frames == 0 and clean.duplicated_states == 0 and clean.timestamp_gaps == 0
    assert clean.frozen_frames == {"head_left": 0, "head_right": 0} and clean.decoded_frames == {"head_left": 6, "head_right": 6}
    assert clean.mean_command_latency_s == pytest.approx(0.02) and clean.unknown_latency == 0
    assert flawed.dropped_frames == 3 and flawed.max_gap_s == pytest.approx(4 / 30)
    assert flawed.repeated_camera_frames == {"head_left": 1, "head_right": 1}
    assert flawed.frozen_frames == {"head_left": 1, "head_right": 1}
    assert flawed.unknown_latency == 8 and flawed.mean_command_latency_s is None
    assert flawed.non_finite == 0 and flawed.timestamp_gaps == 0
    assert clean.safety_frames == {} and flawed.safety_frames == {"damp": 2}
    assert len(report.warnings) == 1 and report.warnings[0].startswith("episode 1:")
    text = format_report(report)
    assert "3 dropped frames" in text and "frozen head_left" in text and text.endswith("OK")
    assert "2 frames in safety damp" in text


def test_cli_exit_codes(recorded, capsys):
    assert cli.main(["dataset", "check", str(recorded), "--repo-id", REPO_ID]) == 0
    assert "success: 1/2 labelled episodes" in capsys.readouterr().out
    assert cli.main(["dataset", "check", str(recorded), "--strict"]) == 1  # the flawed episode
    capsys.readouterr()
    assert cli.main(["dataset", "check", str(recorded), "--json", "--no-decode"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and [e["length"] for e in report["episodes"]] == [6, 8]


def test_corrupted_parquet_is_an_error(recorded, tmp_path, capsys):
    root = copy_of(recorded, tmp_path)
    data = root / "data/chunk-000/file-001.parquet"
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    report = check_dataset(root, REPO_ID)
    assert not report.ok
    assert any("data/chunk-000/file-001.parquet is not a readable parquet file" in e for e in report.errors)
    assert cli.main(["dataset", "check", str(root)]) == 1
    assert "CORRUPTED" in capsys.readouterr().out


def test_corrupted_video_is_an_error(recorded, tmp_path):
    root = copy_of(recorded, tmp_path)
    video = root / "videos/observation.images.head_right/chunk-000/file-000.mp4"
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    report = check_dataset(root, REPO_ID)
    assert not report.ok
    assert any("episode 0" in e and "head_right" in e for e in report.errors), report.errors
    assert cli.main(["dataset", "check", str(root)]) == 1


def test_missing_metadata_and_non_finite_values_are_errors(recorded, tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = copy_of(recorded, tmp_path)
    path = root / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    frame = table.to_pandas()
    action = np.array(frame.at[2, "action"], dtype=np.float32)
    action[4] = np.nan
    frame.at[2, "action"] = action
    pq.write_table(pa.Table.from_pandas(frame, schema=table.schema, preserve_index=False), path)
    report = check_dataset(root, REPO_ID, decode=False)
    assert any("episode 0: 1 non-finite values in action" in e for e in report.errors), report.errors

    (root / "meta/episodes/chunk-000/file-001.parquet").unlink()  # would make LeRobot go to the hub
    report = check_dataset(root, REPO_ID)
    assert not report.ok and "episode metadata holds 1 episodes, info.json says 2" in report.errors

    assert not check_dataset(tmp_path / "nothing", REPO_ID).ok
    assert cli.main(["dataset", "check", str(tmp_path / "nothing")]) == 1


def test_leftovers_of_an_interrupted_recording_are_a_warning(recorded, tmp_path):
    root = copy_of(recorded, tmp_path)
    (root / "tmpabc123").mkdir()
    (root / "tmpabc123" / "observation.images.head_left_streaming.mp4").write_bytes(b"partial")
    report = check_dataset(root, REPO_ID, decode=False)
    assert report.ok and any("interrupted recording" in w for w in report.warnings)
