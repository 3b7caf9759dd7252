"""Command replay: re-running a recorded episode's commands reproduces it (deterministic sim), and the gate trips."""

from __future__ import annotations

import json
import shutil

import pytest

from ulc_teleop.cli import main

REPO_ID = "local/test_replay"


def _record(root, fps: int | None = None):
    """One short baseline push_box episode (hands raised, walking toward the table), 64x48 images."""
    from ulc_teleop.tasks.runner import run_task

    run_task("push_box", 1, root, REPO_ID, seed=0, controller="baseline", image_size=(64, 48), fps=fps, max_seconds=4.0,
             log=lambda _: None)
    return root


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("replay") / "ds")


@pytest.mark.timeout(120)
def test_replay_with_the_recording_controller_has_small_drift(recorded, tmp_path, capsys):
    report_path = tmp_path / "replay.json"
    assert main(["replay", str(recorded), "--repo-id", REPO_ID, "--episode", "0", "--json", str(report_path)]) == 0
    out = capsys.readouterr().out
    assert "result: PASS" in out and "from the recorded scene" in out
    report = json.loads(report_path.read_text())
    assert report["compared"] == report["frames"] == 120
    # Same start, same controller, deterministic sim: only float32 commands and their 30 -> 50 Hz
    # interpolation differ.  While the arms rise (0.2 m in 1.2 s) the interpolated arm commands differ
    # from the 50 Hz ones, and the baseline's legs answer the difference: measured 0.011 rad joint RMS,
    # 7 mm of height and 2.9 cm of drift in 4 s (the exact-rate replay below: 3e-7).
    assert report["joint_q_rms"] < 0.02
    assert report["root_height_max"] < 0.015
    assert report["base_xy_max"] is not None and report["base_xy_max"] < 0.06


@pytest.mark.timeout(120)
def test_replay_at_the_control_rate_reproduces_the_episode(tmp_path, capsys):
    """Recorded at the control rate (50 fps) nothing is interpolated: only the float32 commands differ."""
    root = _record(tmp_path / "ds", fps=50)
    report_path = tmp_path / "replay.json"
    assert main(["replay", str(root), "--repo-id", REPO_ID, "--episode", "0", "--json", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    assert report["compared"] == report["frames"] == 200
    assert report["joint_q_rms"] < 1e-5 and report["root_height_max"] < 1e-5 and report["base_xy_max"] < 1e-4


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


def test_replay_defaults_to_the_recording_controller_and_says_when_it_cannot(recorded, tmp_path, capsys):
    assert main(["replay", str(recorded), "--repo-id", REPO_ID, "--episode", "0", "--max-drift", "1e-9"]) == 1
    assert "recorded with baseline, replayed with baseline" in capsys.readouterr().out
    copy = tmp_path / "ds"
    shutil.copytree(recorded, copy)
    for sidecar in (copy / "meta").glob("ulc_teleop*.json"):  # as if recorded by a controller that does not replay
        sidecar.write_text(sidecar.read_text().replace('"name": "baseline"', '"name": "oracle"'))
    assert main(["replay", str(copy), "--repo-id", REPO_ID, "--episode", "0"]) == 2
    assert "recorded with the 'oracle' controller, which does not replay" in capsys.readouterr().err
    assert main(["replay", str(copy), "--repo-id", REPO_ID, "--episode", "0", "--controller", "baseline",
                 "--max-drift", "1e-9"]) == 1
    assert "recorded with oracle, replayed with baseline" in capsys.readouterr().out


def test_replay_refuses_an_unreadable_trajectory_and_a_clock_that_goes_back(recorded, tmp_path, capsys):
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    copy = tmp_path / "ds"
    shutil.copytree(recorded, copy)
    trajectory = next((copy / "meta/ulc_teleop_tasks").glob("episode_*.npz"))
    trajectory.write_bytes(b"not a zip file")  # as a kill mid-write left it before writes were atomic
    assert main(["replay", str(copy), "--repo-id", REPO_ID, "--episode", "0"]) == 2
    assert f"{trajectory} is unreadable" in capsys.readouterr().err
    shutil.rmtree(copy)
    shutil.copytree(recorded, copy)
    data = next((copy / "data").glob("*/*.parquet"))
    table = pq.read_table(data)
    times = np.asarray(table["timing.robot_time"].to_pylist(), dtype=np.float64)
    times[len(times) // 2:] -= times[len(times) // 2]  # a reset pose half-way, recorded before episodes split on it
    column = table.schema.get_field_index("timing.robot_time")
    pq.write_table(table.set_column(column, table.schema.field(column), pa.array(times.tolist(), table.schema.field(column).type)), data)
    assert main(["replay", str(copy), "--repo-id", REPO_ID, "--episode", "0"]) == 2
    assert "robot time goes back" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["info", "parquet", "sidecar"])
def test_a_damaged_dataset_file_is_named_and_exits_2(recorded, tmp_path, capsys, damage):
    copy = tmp_path / "ds"
    shutil.copytree(recorded, copy)
    target = {"info": copy / "meta/info.json", "sidecar": copy / "meta/ulc_teleop.json",
              "parquet": next(copy.glob("data/*/*.parquet"))}[damage]
    target.write_bytes(target.read_bytes()[: len(target.read_bytes()) // 2])  # truncated, as a crash leaves a file
    assert main(["replay", str(copy), "--repo-id", REPO_ID, "--episode", "0"]) == 2
    assert "is unreadable" in capsys.readouterr().err


def test_the_recorded_trip_comes_from_the_control_mode_column_too(recorded):
    import numpy as np

    from ulc_teleop.recording import features as F
    from ulc_teleop.replay import load_episode

    episode = load_episode(recorded, 0)
    assert episode.modes is not None and len(episode.modes) == episode.frames and not episode.damped
    episode.modes = np.full(episode.frames, F.CONTROL_MODES.index("damp"))
    assert episode.damped
