"""Check a recorded dataset: does it load, do its frames decode, what is in it.

``ulc-teleop dataset check PATH [--repo-id ID]`` (or :func:`check_dataset`):

* **errors** -- the dataset is corrupted or unloadable: unreadable parquet or
  JSON, ``LeRobotDataset(repo_id, root=PATH)`` failing, a video that does not
  decode or holds another number of frames than its episode, inconsistent
  indices, non-finite numbers.  Any error makes the command exit 1.
* **warnings** -- recording quality: dropped frames (gaps in
  ``timing.robot_time`` longer than 1.5 frame periods, counted as the frame
  slots they skip), duplicated state samples (robot time not advancing),
  repeated camera frames (the same ``timing.camera_time`` recorded twice:
  the camera runs slower than the dataset fps), frozen frames (identical
  consecutive images although their capture time differs), timestamp gaps
  (LeRobot ``timestamp`` steps other than 1/fps), frames the safety layer
  held or damped (``control.mode``), files an interrupted recording left
  behind.  Exit 0 unless ``--strict``.

Per episode it reports length, duration, task and success (from
``meta/ulc_teleop.json``; ``-`` when unlabelled).  Everything is read from
local files; nothing touches the Hugging Face hub.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ulc_teleop import report_json
from ulc_teleop.recording import features as F

FROZEN_MEAN_ABS_DIFF = 0.5  # grey levels: below this two decoded frames count as identical
DROP_FACTOR = 1.5  # a robot-time step above this many frame periods skipped frames
TIMESTAMP_TOLERANCE = 1e-4  # s, as LeRobot's own loader


@dataclass
class EpisodeReport:
    index: int
    length: int
    duration_s: float
    task: str
    success: bool | None
    dropped_frames: int = 0
    max_gap_s: float = 0.0
    duplicated_states: int = 0
    backward_steps: int = 0
    repeated_camera_frames: dict[str, int] = field(default_factory=dict)
    frozen_frames: dict[str, int] = field(default_factory=dict)
    decoded_frames: dict[str, int] = field(default_factory=dict)
    timestamp_gaps: int = 0
    non_finite: int = 0
    unknown_latency: int = 0
    mean_command_latency_s: float | None = None
    safety_frames: dict[str, int] = field(default_factory=dict)  # frames the safety layer held or damped, by mode


@dataclass
class DatasetReport:
    root: str
    repo_id: str
    fps: int | None = None
    robot_type: str | None = None
    total_frames: int = 0
    controller: dict = field(default_factory=dict)
    episodes: list[EpisodeReport] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors

    def to_dict(self) -> dict:
        return {**asdict(self), "ok": self.ok}


def check_dataset(root: Path | str, repo_id: str | None = None, *, decode: bool = True) -> DatasetReport:
    """Load and inspect the dataset at ``root``; never raises for a bad dataset (see ``report.errors``)."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    root = Path(root)
    report = DatasetReport(root=str(root), repo_id=repo_id or f"local/{root.name}")
    try:
        _check(root, report, decode)
    except Exception as error:  # noqa: BLE001 -- whatever breaks is a finding about the dataset
        report.errors.append(f"check aborted: {type(error).__name__}: {error}")
    return report


def _check(root: Path, report: DatasetReport, decode: bool) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    info_path = root / "meta/info.json"
    if not info_path.is_file():
        report.errors.append(f"{info_path} not found: not a LeRobot dataset")
        return
    try:
        info = json.loads(info_path.read_text())
        report.fps, report.robot_type, report.total_frames = int(info["fps"]), info.get("robot_type"), int(info["total_frames"])
    except (ValueError, KeyError, TypeError) as error:
        report.errors.append(f"meta/info.json is unreadable: {error}")
        return
    from ulc_teleop.recording.recorder import read_sidecar, recording_in_progress, uncommitted

    if recording_in_progress(root):
        report.warnings.append("a recorder is writing to this dataset now: this report covers its saved episodes")
    elif leftovers := uncommitted(root):
        listed = ", ".join(leftovers[:5]) + (" ..." if len(leftovers) > 5 else "")
        if all(item.endswith("(staging directory)") for item in leftovers):
            report.warnings.append(f"an interrupted recording left staging directories: {listed}")
        else:  # LeRobot may not open it as it stands, and what it would open is not what was saved
            report.errors.append(f"a save was interrupted (a crash or a kill while an episode was written): {listed}. "
                                 f"`ulc-teleop dataset recover {root}` rolls it back to its last saved episode "
                                 "(so does the next recording into it)")
            return
    if info["total_episodes"] == 0:
        report.warnings.append("the dataset has no episodes yet")
        return

    # Every parquet file must be readable before LeRobot opens the dataset: a
    # missing or broken metadata file would otherwise send it to the hub.
    tables = {}
    for pattern in ("meta/tasks.parquet", "meta/episodes/*/*.parquet", "data/*/*.parquet"):
        paths = sorted(root.glob(pattern))
        if not paths:
            report.errors.append(f"no {pattern} file")
        for path in paths:
            try:
                tables[path.relative_to(root).as_posix()] = pq.read_table(path)
            except Exception as error:  # noqa: BLE001
                report.errors.append(f"{path.relative_to(root)} is not a readable parquet file: {error}")
    if report.errors:
        return
    episode_rows = sum(t.num_rows for name, t in tables.items() if name.startswith("meta/episodes/"))
    frame_rows = sum(t.num_rows for name, t in tables.items() if name.startswith("data/"))
    if episode_rows != info["total_episodes"]:
        report.errors.append(f"episode metadata holds {episode_rows} episodes, info.json says {info['total_episodes']}")
    if frame_rows != report.total_frames:
        report.errors.append(f"data files hold {frame_rows} frames, info.json says {report.total_frames}")
    if report.errors:
        return  # LeRobot would fall back to downloading from the hub

    try:
        sidecar = read_sidecar(root)
    except ValueError as error:
        report.errors.append(f"meta/ulc_teleop.json is unreadable: {error}")
        sidecar = {}
    report.controller = sidecar.get("controller", {})

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    try:
        dataset = LeRobotDataset(report.repo_id, root=root)
    except Exception as error:  # noqa: BLE001
        report.errors.append(f"LeRobotDataset({report.repo_id!r}, root=...) failed: {type(error).__name__}: {error}")
        return
    fps = dataset.fps
    episodes = dataset.meta.episodes.to_pandas()
    data = pa.concat_tables([t for name, t in sorted(tables.items()) if name.startswith("data/")]).to_pandas()
    labels = sidecar.get("episodes", {})
    frames_by_episode = {int(e): rows for e, rows in data.groupby("episode_index")}
    video_keys = [k for k, ft in dataset.meta.features.items() if ft["dtype"] == "video"]

    for _, meta in episodes.iterrows():
        index = int(meta["episode_index"])
        rows = frames_by_episode.get(index)
        label = labels.get(str(index), {})
        tasks = meta["tasks"]
        episode = EpisodeReport(index=index, length=int(meta["length"]), duration_s=int(meta["length"]) / fps,
                                task=label.get("task") or (str(tasks[0]) if len(tasks) else ""), success=label.get("success"))
        report.episodes.append(episode)
        if rows is None:
            report.errors.append(f"episode {index}: no frames in the data files")
            continue
        rows = rows.sort_values("frame_index")
        _check_rows(index, rows, meta, fps, episode, report)
        if decode:
            for key in video_keys:
                _check_video(dataset, root, key, index, meta, rows, episode, report)
            for position in sorted({int(meta["dataset_from_index"]), int(meta["dataset_to_index"]) - 1}):
                try:
                    dataset[position]  # LeRobot's own decoder, with its timestamp tolerance
                except Exception as error:  # noqa: BLE001
                    report.errors.append(f"episode {index}: LeRobot cannot load frame {position}: {type(error).__name__}: {error}")
    _summarise(report)


def _column(rows, name) -> np.ndarray | None:
    if name not in rows:
        return None
    values = rows[name].to_numpy()
    return np.stack(values) if values.dtype == object else values


def _check_rows(index, rows, meta, fps, episode: EpisodeReport, report: DatasetReport) -> None:
    n = len(rows)
    if n != episode.length:
        report.errors.append(f"episode {index}: {n} frames in the data, {episode.length} in the episode metadata")
    if not np.array_equal(rows["frame_index"].to_numpy(), np.arange(n)):
        report.errors.append(f"episode {index}: frame_index is not 0..{n - 1}")
    start = int(meta["dataset_from_index"])
    if not np.array_equal(rows["index"].to_numpy(), np.arange(start, start + n)):
        report.errors.append(f"episode {index}: global index is not {start}..{start + n - 1}")
    timestamps = rows["timestamp"].to_numpy(np.float64)
    steps = np.diff(timestamps)
    episode.timestamp_gaps = int(np.sum(np.abs(steps - 1.0 / fps) > TIMESTAMP_TOLERANCE)) + int(abs(timestamps[0]) > TIMESTAMP_TOLERANCE)
    for name in rows.columns:
        values = _column(rows, name)
        if values is not None and np.issubdtype(values.dtype, np.floating):
            bad = int(np.sum(~np.isfinite(values)))
            if bad:
                episode.non_finite += bad
                report.errors.append(f"episode {index}: {bad} non-finite values in {name}")
    robot_time = _column(rows, F.ROBOT_TIME)
    if robot_time is not None and n > 1:
        dt = np.diff(robot_time.astype(np.float64).reshape(n))
        episode.duplicated_states = int(np.sum(dt == 0))
        episode.backward_steps = int(np.sum(dt < 0))
        gaps = dt[dt > DROP_FACTOR / fps]
        episode.dropped_frames = int(np.sum(np.maximum(np.round(gaps * fps) - 1, 1)))
        episode.max_gap_s = float(dt.max())
    camera_time = _column(rows, F.CAMERA_TIME)
    if camera_time is not None and n > 1:
        camera_time = camera_time.reshape(n, -1)
        for c, camera in enumerate(F.CAMERAS[: camera_time.shape[1]]):
            episode.repeated_camera_frames[camera] = int(np.sum(np.diff(camera_time[:, c]) == 0))
    modes = _column(rows, F.CONTROL_MODE)
    if modes is not None:
        counts = np.bincount(modes.reshape(n).astype(np.int64), minlength=len(F.CONTROL_MODES))
        episode.safety_frames = {mode: int(count) for mode, count in zip(F.CONTROL_MODES[1:], counts[1:], strict=False)
                                 if count}
    known = _column(rows, F.COMMAND_LATENCY_KNOWN)
    latency = _column(rows, F.COMMAND_LATENCY)
    if known is not None and latency is not None:
        known = known.reshape(n).astype(bool)
        episode.unknown_latency = int(np.sum(~known))
        if known.any():
            episode.mean_command_latency_s = float(np.mean(latency.reshape(n)[known]))


def _check_video(dataset, root: Path, key: str, index: int, meta, rows, episode: EpisodeReport, report: DatasetReport) -> None:
    import av

    camera = key.rsplit(".", 1)[-1]
    try:
        path = root / dataset.meta.get_video_file_path(index, key)
        start = float(meta[f"videos/{key}/from_timestamp"])
        stop = float(meta[f"videos/{key}/to_timestamp"])
    except Exception as error:  # noqa: BLE001
        report.errors.append(f"episode {index}: no video metadata for {key}: {error}")
        return
    if not path.is_file():
        report.errors.append(f"episode {index}: video {path.relative_to(root)} is missing")
        return
    half = 0.5 / dataset.fps
    count, frozen, previous = 0, 0, None
    camera_time = _column(rows, F.CAMERA_TIME)
    column = F.CAMERAS.index(camera) if camera in F.CAMERAS else None
    try:
        with av.open(str(path)) as container:
            for frame in container.decode(video=0):
                if frame.time is None or not (start - half <= frame.time < stop - half):
                    continue
                plane = frame.planes[0]
                luma = np.frombuffer(plane, np.uint8).reshape(plane.height, plane.line_size)[:, : frame.width].astype(np.int16)
                if previous is not None and np.mean(np.abs(luma - previous)) < FROZEN_MEAN_ABS_DIFF:
                    same_capture = (camera_time is not None and column is not None and count < len(camera_time)
                                    and camera_time[count, column] == camera_time[count - 1, column])
                    frozen += 0 if same_capture else 1
                previous = luma
                count += 1
    except Exception as error:  # noqa: BLE001
        report.errors.append(f"episode {index}: video {path.relative_to(root)} does not decode: {type(error).__name__}: {error}")
        return
    episode.decoded_frames[camera] = count
    episode.frozen_frames[camera] = frozen
    if count != episode.length:
        report.errors.append(f"episode {index}: video {path.relative_to(root)} has {count} frames for the episode, expected {episode.length}")


def _summarise(report: DatasetReport) -> None:
    for e in report.episodes:
        found = []
        if e.dropped_frames:
            found.append(f"{e.dropped_frames} dropped frames (longest gap {e.max_gap_s * 1000:.0f} ms)")
        if e.duplicated_states:
            found.append(f"{e.duplicated_states} duplicated state samples")
        if e.backward_steps:
            found.append(f"robot time went back {e.backward_steps} times")
        for camera, count in e.repeated_camera_frames.items():
            if count:
                found.append(f"{count} repeated {camera} frames (camera slower than {report.fps} fps?)")
        for camera, count in e.frozen_frames.items():
            if count:
                found.append(f"{count} frozen {camera} frames")
        if e.timestamp_gaps:
            found.append(f"{e.timestamp_gaps} timestamp gaps")
        for mode, count in e.safety_frames.items():
            found.append(f"{count} frames in safety {mode} (the safety layer moved the robot, not the operator)")
        if found:
            report.warnings.append(f"episode {e.index}: " + ", ".join(found))


def _yes_no(value: bool | None) -> str:
    return "-" if value is None else ("yes" if value else "no")


def format_report(report: DatasetReport) -> str:
    lines = [f"dataset {report.root} ({report.repo_id}): {len(report.episodes)} episodes, {report.total_frames} frames, "
             f"{report.fps} fps, robot {report.robot_type}"]
    if report.controller:
        lines.append("controller: " + ", ".join(f"{k} {v}" for k, v in report.controller.items()))
    if report.episodes:
        lines.append(f"{'ep':>4} {'frames':>7} {'secs':>7} {'success':>7} {'dropped':>7} {'dup':>4} {'repeat L/R':>10} "
                     f"{'frozen L/R':>10} {'ts gaps':>7} {'latency':>8}  task")
        for e in report.episodes:
            repeat = "/".join(str(e.repeated_camera_frames.get(c, "-")) for c in F.CAMERAS)
            frozen = "/".join(str(e.frozen_frames.get(c, "-")) for c in F.CAMERAS)
            latency = "-" if e.mean_command_latency_s is None else f"{e.mean_command_latency_s * 1000:.0f} ms"
            lines.append(f"{e.index:>4} {e.length:>7} {e.duration_s:>7.2f} {_yes_no(e.success):>7} {e.dropped_frames:>7} "
                         f"{e.duplicated_states:>4} {repeat:>10} {frozen:>10} {e.timestamp_gaps:>7} {latency:>8}  {e.task}")
        labelled = [e.success for e in report.episodes if e.success is not None]
        if labelled:
            lines.append(f"success: {sum(labelled)}/{len(labelled)} labelled episodes")
    lines += [f"warning: {w}" for w in report.warnings]
    lines += [f"ERROR: {e}" for e in report.errors]
    lines.append("OK" if report.ok else f"CORRUPTED: {len(report.errors)} error(s)")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="the dataset root directory")
    parser.add_argument("--repo-id", help="repo id to load it as (default local/<directory name>)")
    parser.add_argument("--no-decode", action="store_true", help="skip decoding the videos")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--strict", action="store_true", help="exit 1 on warnings (dropped/frozen frames, ...) too")


def run(args) -> int:
    report = check_dataset(Path(args.path), args.repo_id, decode=not args.no_decode)
    print(report_json.dumps(report.to_dict()) if args.json else format_report(report))
    if not report.ok:
        return 1
    return 1 if args.strict and report.warnings else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ulc-teleop dataset check", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
