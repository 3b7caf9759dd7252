"""Record teleoperation episodes into a local LeRobot (v3.0) dataset, crash-safely.

:class:`Recorder` is the synchronous API (one episode at a time, frames handed
in by the caller); :class:`BusRecorder` drives one from the message bus.

Crash safety
------------
LeRobot 0.6.1 keeps the data and episode-metadata parquet files of a writer
open until ``finalize()`` (their footers are written on close), buffers
episode metadata in memory, and rewrites ``meta/info.json`` (episode and frame
counts) and ``meta/stats.json`` in place during every ``save_episode``.  A
process killed with episodes saved but not finalized therefore leaves an
unloadable dataset.  The recorder works around this with public API only:

1. Each episode is written by its own writer: ``save_episode()`` is followed by
   ``finalize()`` and the dataset is re-opened with ``LeRobotDataset.resume``
   for the next episode.  A resumed writer always starts new data, episode
   metadata and video files, so a saved episode's files are never touched
   again (no appending to a finished parquet file, no video concatenation).
2. After finalize the recorder *commits*: it copies the small mutable metadata
   files (``info.json``, ``stats.json``, ``tasks.parquet``, ``ulc_teleop.json``)
   and a manifest of every data/video file (path and size) into a new
   ``.ulc_teleop/commit-NNNNNN`` directory (written as ``commit-tmp`` then
   renamed, so it exists complete or not at all), fsyncing the new files.
3. Opening a dataset (a new :class:`Recorder`, or after a failure) first
   *recovers*: files under ``data/``, ``meta/episodes/``, ``videos/``,
   ``images/`` that are not in the latest commit's manifest and LeRobot's
   ``tmp*`` staging directories are deleted, and the metadata files are
   restored from the commit if they differ.

While an episode is being recorded nothing of it is in the dataset's files
(frames go to the streaming encoder's temporary mp4 and to memory), so a kill
at that point leaves the dataset exactly as the last commit, loadable by plain
``LeRobotDataset(repo_id, root=...)`` even before any recovery.  Only a kill
inside the short ``save_episode()`` window can leave half-written files; the
next open rolls them back (the episode is then absent, never half present).

A full disk (``ENOSPC`` from any write, including inside the encoder threads)
or any other failure while writing rolls back to the last commit the same way
and stops the recorder with a :class:`DiskFullError` / :class:`RecordingError`
naming the dataset and how many episodes it still holds.  Before that, the
free space is checked when an episode starts and every few frames, so a disk
that is merely getting full stops recording cleanly (``min_free_bytes``).

Metadata
--------
LeRobot drops unknown keys of ``info.json`` when it rewrites it, so the
controller name and policy version, per-episode success labels and the
recorder's notes live in a sidecar, ``meta/ulc_teleop.json`` (see
:func:`read_sidecar`); LeRobot ignores it when loading.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import json
import logging
import math
import os
import shutil
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
from PIL import Image

from ulc_teleop.recording import features as F
from ulc_teleop.transport import messages as M

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]
DATASETS_DIR = REPO_ROOT / "datasets"
DEFAULT_REPO_ID = "local/ulc_teleop"
DEFAULT_VCODEC = "libsvtav1"
DEFAULT_TASK = "teleoperation"
DEFAULT_MIN_FREE_BYTES = 256 * 1024**2
SIDECAR = "meta/ulc_teleop.json"
STATE_DIR = ".ulc_teleop"
SIDECAR_FORMAT = "ulc_teleop.recording/1"
# The bus recorder's queues: 60 s of 50 Hz states and controls, should its thread stall, and
# per camera 64 frames to match each state's time: 2.1 s at 30 fps, 4.3 s at the robot node's
# 15, longer than an episode's save (0.8-1.2 s, README), which the thread may spend before it
# samples the states queued meanwhile (decoded, 0.23 MB each at 320x240: 29 MB for both).
EVENT_BACKLOG = 3000
IMAGE_BACKLOG = 64
# The mutable metadata files a commit snapshots (relative to the dataset root).
META_FILES = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", SIDECAR)
# Directories whose files are immutable once committed; anything else in them is uncommitted.
DATA_DIRS = ("data", "meta/episodes", "videos", "images")
SPACE_CHECK_EVERY = 10  # frames


class RecordingError(RuntimeError):
    """Recording failed and stopped; the dataset was rolled back to its last saved episode."""


class DiskFullError(RecordingError):
    """The disk is (nearly) full; recording stopped and the dataset holds only fully saved episodes."""


def default_root(repo_id: str) -> Path:
    """Where a dataset lives unless told otherwise: ``<repo>/datasets/<repo_id>``."""
    return DATASETS_DIR / repo_id


def _is_disk_full(error: BaseException) -> bool:
    for exc in _chain(error):
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        if "No space left on device" in str(exc) or "Disk quota exceeded" in str(exc):
            return True
    return False


def _chain(error: BaseException):
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        yield error
        error = error.__cause__ or error.__context__


# ---- commits and recovery ------------------------------------------------------------------------


def _fsync(path: Path) -> None:
    flags = os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0)
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` so that a crash leaves the old file or the new one, never a part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def _data_files(root: Path) -> dict[str, int]:
    """Relative path -> size of every file under the data directories."""
    files = {}
    for name in DATA_DIRS:
        base = root / name
        if base.is_dir():
            for path in base.rglob("*"):
                if path.is_file():
                    files[path.relative_to(root).as_posix()] = path.stat().st_size
    return files


def _commits(root: Path) -> list[Path]:
    state = root / STATE_DIR
    if not state.is_dir():
        return []
    return sorted(p for p in state.iterdir() if p.is_dir() and p.name.startswith("commit-") and p.name[7:].isdigit())


def latest_commit(root: Path) -> dict | None:
    """The manifest of the newest commit (``episodes``, ``frames``, ``files``, ``dir``), or None."""
    commits = _commits(Path(root))
    if not commits:
        return None
    manifest = json.loads((commits[-1] / "manifest.json").read_text())
    manifest["dir"] = commits[-1]
    return manifest


def commit(root: Path) -> Path:
    """Snapshot the dataset's current (finalized, consistent) state as the state to recover to."""
    root = Path(root)
    state = root / STATE_DIR
    state.mkdir(exist_ok=True)
    previous = latest_commit(root)
    old_files = previous["files"] if previous else {}
    files = _data_files(root)
    for rel in files.keys() - old_files.keys():  # new episode files must be on disk before the commit says so
        _fsync(root / rel)
    info = json.loads((root / "meta/info.json").read_text())
    tmp = state / "commit-tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    for rel in META_FILES:
        if (root / rel).exists():
            shutil.copyfile(root / rel, tmp / Path(rel).name)
            _fsync(tmp / Path(rel).name)
    manifest = {"episodes": info["total_episodes"], "frames": info["total_frames"], "files": files,
                "time": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}
    write_atomic(tmp / "manifest.json", json.dumps(manifest, indent=1).encode())
    _fsync(tmp)
    number = int(previous["dir"].name[7:]) + 1 if previous else 0
    final = state / f"commit-{number:06d}"
    os.rename(tmp, final)
    _fsync(state)
    for old in _commits(root)[:-1]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def uncommitted(root: Path) -> list[str]:
    """What :func:`recover` would remove or restore (empty when the dataset is at its last commit)."""
    root = Path(root)
    manifest = latest_commit(root)
    if manifest is None:
        return []
    found = [f"{rel} (uncommitted file)" for rel in sorted(_data_files(root).keys() - manifest["files"].keys())]
    found += [f"{p.name}/ (staging directory)" for p in sorted(root.glob("tmp*")) if p.is_dir()]
    for rel in META_FILES:
        saved, live = manifest["dir"] / Path(rel).name, root / rel
        if saved.exists() and (not live.exists() or live.read_bytes() != saved.read_bytes()):
            found.append(f"{rel} (differs from the last commit)")
        elif not saved.exists() and live.exists():
            found.append(f"{rel} (not in the last commit)")
    return found


def recover(root: Path) -> list[str]:
    """Roll the dataset back to its last commit: delete uncommitted files, restore metadata.

    Returns what was done.  Raises :class:`RecordingError` when a committed
    file is missing or changed size (damage no rollback can repair).
    """
    root = Path(root)
    manifest = latest_commit(root)
    if manifest is None:
        return []
    actions = []
    tmp = root / STATE_DIR / "commit-tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    # Delete first: frees the space a full disk needs for the restores below.
    for rel in sorted(_data_files(root).keys() - manifest["files"].keys()):
        (root / rel).unlink()
        actions.append(f"removed uncommitted {rel}")
    for staging in sorted(root.glob("tmp*")):
        if staging.is_dir():
            shutil.rmtree(staging, ignore_errors=True)
            actions.append(f"removed staging directory {staging.name}")
    for name in DATA_DIRS:
        base = root / name
        if base.is_dir():
            for directory in sorted((p for p in base.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
                with contextlib.suppress(OSError):
                    directory.rmdir()  # only empty ones
    for rel in META_FILES:
        saved, live = manifest["dir"] / Path(rel).name, root / rel
        if saved.exists():
            if not live.exists() or live.read_bytes() != saved.read_bytes():
                write_atomic(live, saved.read_bytes())
                actions.append(f"restored {rel}")
        elif live.exists():
            live.unlink()
            actions.append(f"removed {rel}")
    damaged = [rel for rel, size in manifest["files"].items()
               if not (root / rel).is_file() or (root / rel).stat().st_size != size]
    if damaged:
        raise RecordingError(f"dataset {root} is damaged: committed files missing or changed: {', '.join(damaged[:5])}")
    if actions:
        log.warning("recovered %s to its last commit (%d episodes): %s", root, manifest["episodes"], "; ".join(actions))
    return actions


def recover_dataset(root: Path) -> list[str]:
    """:func:`recover` for a person (``ulc-teleop dataset recover``): refused while a recorder writes to
    ``root`` or when it is not a dataset this project recorded."""
    root = Path(root)
    if not (root / "meta/info.json").is_file():
        raise RecordingError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    if latest_commit(root) is None:
        raise RecordingError(f"{root} has no saved state to go back to: not recorded by ulc_teleop")
    fd = _lock(root)  # raises while a recorder writes to it
    try:
        return recover(root)
    finally:
        os.close(fd)


def _lock(root: Path) -> int:
    """Hold ``.ulc_teleop/lock`` exclusively while recording (released by the kernel even on SIGKILL)."""
    import fcntl

    path = root / STATE_DIR / "lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise RecordingError(f"another recorder is writing to {root}") from None
    return fd


def recording_in_progress(root: Path) -> bool:
    """Whether a live Recorder holds the dataset's lock."""
    import fcntl

    path = Path(root) / STATE_DIR / "lock"
    if not path.exists():
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


def read_sidecar(root: Path) -> dict:
    """``meta/ulc_teleop.json``: controller info and per-episode labels (empty dict if absent)."""
    path = Path(root) / SIDECAR
    return json.loads(path.read_text()) if path.exists() else {}


# ---- the recorder -------------------------------------------------------------------------------------


@contextlib.contextmanager
def _private_arrow_cache(directory: Path):
    """Resuming loads the episode metadata through ``datasets``, which caches an Arrow copy of it in
    ``~/.cache/huggingface/datasets`` -- a new copy of all episodes after every saved episode.  Keep
    that copy in one directory of the dataset's own instead, replaced at each re-open."""
    import datasets.config

    shutil.rmtree(directory, ignore_errors=True)  # the previous writer is gone; mapped files may be unlinked
    directory.mkdir(parents=True, exist_ok=True)
    previous = datasets.config.HF_DATASETS_CACHE
    datasets.config.HF_DATASETS_CACHE = directory
    try:
        yield
    finally:
        datasets.config.HF_DATASETS_CACHE = previous



def _quiet_libraries() -> None:
    """libx264/svt-av1 log every stream at info level; datasets draws progress bars (LeRobot re-enables them)."""
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only
    with contextlib.suppress(Exception):
        import datasets

        datasets.disable_progress_bars()
    with contextlib.suppress(Exception):
        import av

        av.logging.set_libav_level(av.logging.ERROR)  # FFmpeg's own callback, which LeRobot restores per episode


class Recorder:
    """Writes episodes of RobotState + two head-camera frames into a LeRobot dataset.

    ``root`` is the dataset directory (default ``datasets/<repo_id>``); an
    existing dataset there is appended to (after :func:`recover`).  ``fps``,
    ``image_size`` (width, height) and ``vcodec`` default to 30, 320x240 and
    ``libsvtav1`` for a new dataset and to the dataset's own settings when
    appending; an explicit value that conflicts with an existing dataset
    raises ``ValueError``.  ``vcodec`` must be an encoder the installed PyAV
    has (``libsvtav1``, ``h264`` = libx264, ...); ``auto`` is refused because it
    may pick a GPU encoder that fails on a machine without one.
    ``controller_info`` (e.g. ``{"name": ..., "policy_version": ...}``) is stored
    in ``meta/ulc_teleop.json`` for the dataset and for every episode.

    Nothing is ever pushed to the Hugging Face hub.  Not thread-safe: call it
    from one thread (:class:`BusRecorder` does).
    """

    def __init__(
        self,
        root: Path | str | None = None,
        repo_id: str = DEFAULT_REPO_ID,
        fps: int | None = None,
        image_size: tuple[int, int] | None = None,
        vcodec: str | None = None,
        controller_info: dict | None = None,
        *,
        crf: int | None = None,
        streaming: bool = True,
        encoder_threads: int | None = None,
        min_free_bytes: int = DEFAULT_MIN_FREE_BYTES,
    ):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self._LeRobotDataset = LeRobotDataset
        self.repo_id = repo_id
        self.root = Path(root) if root is not None else default_root(repo_id)
        self.min_free_bytes = int(min_free_bytes)
        self._streaming = streaming
        self._encoder_threads = encoder_threads
        self._controller = dict(controller_info or {})
        self._failed: RecordingError | None = None
        self._dataset = None
        self._episode: dict | None = None
        self._last_saved: int | None = None
        self.last_save_s = 0.0  # wall time of the last save_episode(), and its steps
        self.last_save_steps: dict[str, float] = {}
        _quiet_libraries()
        if vcodec == "auto":
            raise ValueError("vcodec='auto' may select a GPU encoder that fails without a GPU; name the encoder (libsvtav1, h264, ...)")

        self._lock_fd: int | None = None
        try:
            self._setup(fps, image_size, vcodec, crf)
        except BaseException:
            dataset, self._dataset = self._dataset, None
            if dataset is not None:
                with contextlib.suppress(Exception):
                    dataset.finalize()
            self._release()
            raise

    def _setup(self, fps, image_size, vcodec, crf) -> None:
        from lerobot.configs import RGBEncoderConfig
        from lerobot.utils.constants import DEFAULT_FEATURES

        existing = (self.root / "meta/info.json").exists()
        if existing:
            self._lock_fd = _lock(self.root)
            recover(self.root)
            info = json.loads((self.root / "meta/info.json").read_text())
            self.fps = int(info["fps"])
            key = F.IMAGE_KEYS[F.CAMERAS[0]]
            if key not in info["features"]:
                raise ValueError(f"{self.root} is a LeRobot dataset without {key}: not recorded by ulc_teleop")
            height, width = info["features"][key]["shape"][:2]
            self.image_size = (int(width), int(height))
            if fps is not None and int(fps) != self.fps:
                raise ValueError(f"{self.root} records at {self.fps} fps; cannot append at {fps} fps")
            if image_size is not None and tuple(image_size) != self.image_size:
                raise ValueError(f"{self.root} records {self.image_size[0]}x{self.image_size[1]} images; cannot append {image_size[0]}x{image_size[1]}")
            expected = F.schema_of(F.dataset_features(self.image_size))
            found = F.schema_of({k: v for k, v in info["features"].items() if k not in DEFAULT_FEATURES})  # LeRobot's own
            if found != expected or info.get("robot_type") != F.ROBOT_TYPE:
                diff = sorted(k for k in expected.keys() | found.keys() if expected.get(k) != found.get(k))
                raise ValueError(f"{self.root} has another schema (differs in {diff or ['robot_type']}); record into a new root")
            recorded_codec = (info["features"][key].get("info") or {}).get("video.codec")
            recorded_codec = {"av1": "libsvtav1"}.get(recorded_codec, recorded_codec)
            if vcodec is not None and recorded_codec is not None and vcodec != recorded_codec:
                raise ValueError(f"{self.root} is encoded with {recorded_codec}; cannot append {vcodec} videos")
            vcodec = vcodec or recorded_codec or DEFAULT_VCODEC
        else:
            self.fps = F.DEFAULT_FPS if fps is None else F.checked_fps(fps)
            self.image_size = F.checked_image_size(image_size or F.DEFAULT_IMAGE_SIZE)
            vcodec = vcodec or DEFAULT_VCODEC
        self.vcodec = vcodec
        encoder_options = {"vcodec": vcodec} if crf is None else {"vcodec": vcodec, "crf": crf}
        self._rgb_encoder = RGBEncoderConfig(**encoder_options)  # raises ValueError if PyAV lacks the encoder

        if existing:
            self._sidecar = read_sidecar(self.root) or self._new_sidecar()
            self._open()
            if latest_commit(self.root) is None:  # a LeRobot dataset we did not record: its present state is the baseline
                self._write_sidecar()
                commit(self.root)
        else:
            if self.root.exists():
                if any(self.root.iterdir()):
                    raise ValueError(f"{self.root} exists, is not empty and holds no LeRobot dataset (no meta/info.json)")
                self.root.rmdir()
            self.root.parent.mkdir(parents=True, exist_ok=True)
            self._dataset = self._LeRobotDataset.create(
                self.repo_id, self.fps, F.dataset_features(self.image_size), root=self.root, robot_type=F.ROBOT_TYPE,
                use_videos=True, rgb_encoder=self._rgb_encoder, streaming_encoding=self._streaming,
                encoder_queue_maxsize=self._queue_size(), encoder_threads=self._encoder_threads,
            )
            self._lock_fd = _lock(self.root)
            self._sidecar = self._new_sidecar()
            self._write_sidecar()
            commit(self.root)

    # ---- state --------------------------------------------------------------------------------------
    @property
    def num_episodes(self) -> int:
        """Episodes saved in the dataset (all sessions)."""
        return int(json.loads((self.root / "meta/info.json").read_text())["total_episodes"])

    @property
    def recording(self) -> bool:
        return self._episode is not None

    @property
    def episode_task(self) -> str | None:
        """The task of the episode being recorded (None when none is)."""
        return None if self._episode is None else self._episode["task"]

    @property
    def episode_frames(self) -> int:
        return 0 if self._episode is None else self._episode["frames"]

    @property
    def failed(self) -> RecordingError | None:
        """The error that stopped this recorder, if any."""
        return self._failed

    def set_controller_info(self, info: dict) -> None:
        """Controller name / policy version for episodes started from now on (and the current one, if unknown so far)."""
        self._controller = dict(info)
        if self._episode is not None and not self._episode["controller"]:
            self._episode["controller"] = dict(info)

    # ---- episodes -------------------------------------------------------------------------------------
    def start_episode(self, task: str = DEFAULT_TASK) -> None:
        self._check_usable()
        if self._episode is not None:
            raise RuntimeError("an episode is already being recorded; save or discard it first")
        if not isinstance(task, str) or not task.strip():
            raise ValueError("an episode needs a task description")
        self._check_space(starting=True)
        if self._dataset is None:
            self._open()
        self._episode = {"task": task, "frames": 0, "success": None, "controller": dict(self._controller),
                         "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                         "robot_time": None}

    def add_frame(self, state, left: np.ndarray, right: np.ndarray, command_latency: float | None = None,
                  camera_times: tuple[float, float] | None = None) -> None:
        """Append one frame: a RobotState, the left and right head images (H x W x 3 uint8).

        ``command_latency`` is operator input -> robot state in seconds (None or
        NaN when unknown); ``camera_times`` the robot times of the two camera
        frames (default: the state's time).  Images of another size are resized.
        Raises ValueError (and records nothing) for a state that lacks what
        the dataset needs; RecordingError / DiskFullError when writing failed.
        """
        self._check_usable()
        if self._episode is None:
            raise RuntimeError("no episode is being recorded; call start_episode() first")
        action, targets, mode = F.action_vectors(state)
        observation = F.state_vector(state)
        latency, known = F.latency_values(command_latency)
        if camera_times is None:
            camera_times = (state.time, state.time)
        frame = {
            F.IMAGE_KEYS["head_left"]: self._image(left),
            F.IMAGE_KEYS["head_right"]: self._image(right),
            F.STATE: observation,
            F.ACTION: action,
            F.JOINT_TARGETS: targets,
            F.CONTROL_MODE: mode,
            F.ROBOT_TIME: np.array([state.time], np.float64),
            F.CAMERA_TIME: np.asarray(camera_times, np.float64).reshape(len(F.CAMERAS)),
            F.COMMAND_LATENCY: latency,
            F.COMMAND_LATENCY_KNOWN: known,
            "task": self._episode["task"],
        }
        if self._episode["frames"] % SPACE_CHECK_EVERY == SPACE_CHECK_EVERY - 1:
            self._check_space(starting=False)
        try:
            self._wait_for_encoder()
            self._dataset.add_frame(frame)
        except Exception as error:
            self._fail(error, "adding a frame")
        episode = self._episode
        episode["frames"] += 1
        episode["robot_time"] = episode["robot_time"] or [state.time, state.time]
        episode["robot_time"][1] = state.time

    def mark(self, success: bool) -> None:
        """Label the current episode -- or, between episodes, the last one saved -- a success or failure."""
        self._check_usable()
        if self._episode is not None:
            self._episode["success"] = bool(success)
            return
        if self._last_saved is None:
            raise RuntimeError("no episode to mark: none is being recorded and none was saved by this recorder")
        self._sidecar["episodes"][str(self._last_saved)]["success"] = bool(success)
        try:
            self._write_sidecar()
            commit(self.root)
        except Exception as error:
            self._fail(error, "labelling an episode")

    def save_episode(self) -> int:
        """Write the current episode (encode, flush, commit) and return its episode index."""
        self._check_usable()
        episode = self._episode
        if episode is None:
            raise RuntimeError("no episode is being recorded")
        if episode["frames"] == 0:
            self.discard_episode()
            raise ValueError("the episode has no frames; nothing was saved")
        index = self._dataset.meta.total_episodes
        started = time.perf_counter()
        _quiet_libraries()
        steps = {}
        try:
            dropped = self._encoder_drops()
            self._dataset.save_episode()
            steps["lerobot_save_episode"] = time.perf_counter() - started
            dropped = max(dropped, self._encoder_drops())
            self._dataset.finalize()
            self._dataset = None
            steps["finalize"] = time.perf_counter() - started - sum(steps.values())
            if dropped:
                raise RecordingError(f"the video encoder dropped {dropped} frame(s), so the videos would not match the data")
            self._sidecar["episodes"][str(index)] = {
                "task": episode["task"], "success": episode["success"], "frames": episode["frames"],
                "robot_time": episode["robot_time"], "controller": episode["controller"], "started": episode["started"],
                "saved": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            }
            if episode["controller"]:
                self._sidecar["controller"] = episode["controller"]
            self._write_sidecar()
            commit(self.root)
            steps["commit"] = time.perf_counter() - started - sum(steps.values())
        except BaseException as error:  # noqa: BLE001 -- Ctrl-C mid-save must roll back as well
            self._fail(error, f"saving episode {index}")
        self._episode = None
        self._last_saved = index
        try:
            self._open()  # ready for the next episode at once
        except Exception as error:  # noqa: BLE001 -- the episode is saved; start_episode() retries
            log.warning("re-opening %s for the next episode failed: %s", self.root, error)
        steps["reopen"] = time.perf_counter() - started - sum(steps.values())
        self.last_save_s = time.perf_counter() - started
        self.last_save_steps = steps
        return index

    def discard_episode(self) -> None:
        """Drop the current episode; nothing of it reaches the dataset."""
        if self._episode is None:
            return
        self._episode = None
        if self._failed is None and self._dataset is not None:
            try:
                self._dataset.clear_episode_buffer()
            except Exception as error:
                self._fail(error, "discarding an episode")

    def close(self) -> None:
        """Discard an unfinished episode and release the writer (idempotent)."""
        if self._episode is not None:
            log.warning("closing the recorder with an unsaved episode of %d frames: discarded", self._episode["frames"])
            self.discard_episode()
        dataset, self._dataset = self._dataset, None
        try:
            if dataset is not None:
                dataset.finalize()
        finally:
            self._release()

    def _release(self) -> None:
        fd, self._lock_fd = getattr(self, "_lock_fd", None), None
        if fd is not None:
            os.close(fd)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- internals -------------------------------------------------------------------------------------
    def _queue_size(self) -> int:
        return 2 * self.fps

    def _open(self) -> None:
        with _private_arrow_cache(self.root / STATE_DIR / "arrow_cache"):
            self._dataset = self._LeRobotDataset.resume(
                self.repo_id, root=self.root, rgb_encoder=self._rgb_encoder, streaming_encoding=self._streaming,
                encoder_queue_maxsize=self._queue_size(), encoder_threads=self._encoder_threads,
            )

    def _new_sidecar(self) -> dict:
        return {"format": SIDECAR_FORMAT, "robot_type": F.ROBOT_TYPE, "control_modes": list(F.CONTROL_MODES),
                "controller": dict(self._controller), "episodes": {}}

    def _write_sidecar(self) -> None:
        write_atomic(self.root / SIDECAR, json.dumps(self._sidecar, indent=1).encode())

    def _image(self, image: np.ndarray) -> np.ndarray:
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"camera images must be H x W x 3 uint8, got {image.dtype} {image.shape}")
        width, height = self.image_size
        if image.shape[:2] != (height, width):
            image = np.asarray(Image.fromarray(image).resize((width, height), Image.BILINEAR))
        return image

    def _check_usable(self) -> None:
        if self._failed is not None:
            raise self._failed

    def _check_space(self, starting: bool) -> None:
        free = shutil.disk_usage(self.root).free
        if free >= self.min_free_bytes:
            return
        what = f"only {free / 1e6:.0f} MB free on the disk of {self.root} (minimum {self.min_free_bytes / 1e6:.0f} MB)"
        if starting:
            raise DiskFullError(f"{what}: not starting an episode; the dataset holds {self.num_episodes} saved episodes")
        frames = self._episode["frames"]
        self.discard_episode()
        error = DiskFullError(f"{what}: recording stopped, the unfinished episode ({frames} frames) was discarded; "
                              f"the dataset holds {self.num_episodes} saved episodes")
        self._failed = error
        raise error

    def _streaming_encoder(self):
        writer = getattr(self._dataset, "writer", None)
        return getattr(writer, "_streaming_encoder", None)

    def _encoder_drops(self) -> int:
        encoder = self._streaming_encoder()
        return sum(getattr(encoder, "_dropped_frames", {}).values()) if encoder is not None else 0

    def _wait_for_encoder(self, timeout: float = 30.0) -> None:
        """Back-pressure: LeRobot drops a frame when an encoder queue stays full for 0.1 s; wait instead."""
        encoder = self._streaming_encoder()
        queues = getattr(encoder, "_frame_queues", None) if encoder is not None else None
        if not queues:
            return
        deadline = time.monotonic() + timeout
        while any(q.full() for q in queues.values()):
            threads = getattr(encoder, "_threads", {})
            if any(not t.is_alive() for t in threads.values()):
                return  # let add_frame surface the encoder's error
            if time.monotonic() > deadline:
                raise RecordingError(f"the video encoder made no progress for {timeout:.0f} s")
            time.sleep(0.002)

    def _abandon_writer(self) -> None:
        """Drop the LeRobot writer without letting it write anything more (its __del__ would finalize)."""
        dataset, self._dataset = self._dataset, None
        if dataset is None:
            return
        writer = getattr(dataset, "writer", None)
        with contextlib.suppress(Exception):
            writer.cancel_pending_videos()
        with contextlib.suppress(Exception):
            writer.close_writer()
        meta = dataset.meta
        with contextlib.suppress(Exception):
            meta._metadata_buffer.clear()
        with contextlib.suppress(Exception):
            if meta._pq_writer is not None:
                meta._pq_writer.close()
        for obj in (writer, meta):
            with contextlib.suppress(Exception):
                obj._finalized = True
        dataset._is_finalized = True

    def _fail(self, error: BaseException, doing: str):
        """Roll back to the last commit, stop the recorder and raise a clear error."""
        frames = self._episode["frames"] if self._episode else 0
        self._episode = None
        self._abandon_writer()
        try:
            recover(self.root)
            self._sidecar = read_sidecar(self.root) or self._new_sidecar()
            state = f"the dataset was rolled back to its {self.num_episodes} saved episodes"
        except Exception as recovery_error:  # noqa: BLE001
            state = f"rolling back failed too ({recovery_error}); the next Recorder on {self.root} will retry"
        lost = f"the unfinished episode ({frames} frames) was discarded" if frames else "nothing was lost"
        if isinstance(error, KeyboardInterrupt):
            self._failed = RecordingError(f"interrupted while {doing}: {lost}; {state}")
            raise error
        kind = DiskFullError if _is_disk_full(error) else RecordingError
        headline = "disk full" if kind is DiskFullError else "recording failed"
        self._failed = kind(f"{headline} while {doing} into {self.root} ({type(error).__name__}: {error}); "
                            f"recording stopped, {lost}; {state}")
        raise self._failed from error


# ---- driving a recorder from the bus ----------------------------------------------------------------------


def _newest_at_or_before(messages: deque, clock: str, t: float):
    """The newest of ``messages`` (oldest first) whose ``clock`` field is at or before ``t``; None when there is none."""
    for message in reversed(list(messages)):
        if getattr(message, clock) <= t:
            return message
    return None


class BusRecorder:
    """Records from the bus: state, head cameras, commands, episode control and controller status.

    Frames are sampled on *robot time* at the dataset fps: the first state
    after an episode starts is recorded, then the first state at or after each
    ``t0 + k / fps`` together with the newest left/right camera frames and the
    command latency (``state.stamp`` minus the ``operator_stamp`` of the newest
    command sent at or before ``state.stamp``; unknown when that command is
    older than ``command_timeout`` or there is none -- both wall clocks, so
    operator and robot machines need synchronised clocks).  A stalled state stream therefore records nothing (the
    gap shows in ``timing.robot_time``) rather than duplicates, and a sim
    running faster than real time is still recorded at the dataset rate.  With
    the 50 Hz state stream and 30 fps, consecutive samples are 20 or 40 ms
    apart (the tick grid), 33 ms on average.

    States and episode control messages are queued in arrival order and
    handled in that order, so a recorder thread that wakes late (a starved
    CPU, an episode being saved) still sees every state, and an episode holds
    exactly the states that arrived between its start and its stop.  Should it
    fall more than ``EVENT_BACKLOG`` states behind, the newest states are
    dropped, never a control message, and the episode they fell in counts them
    as frames not recorded (:attr:`skipped`, the status's ``last_event``; the
    gap shows in ``timing.robot_time``).  Each
    frame takes each camera's newest image taken at or before the state's
    robot time; a state older than every image kept (the thread fell more
    than ``IMAGE_BACKLOG`` frames behind) is skipped, never paired with a
    later image.

    Episode control messages start/stop (save)/discard/mark episodes;
    ``mark_*`` between episodes labels the last saved one.  The recorder runs
    in its own thread (:meth:`start`); a RecordingError (e.g. a full disk)
    stops it and is kept in :attr:`error`.  What it does goes back on the bus
    (``recorder``, :class:`~ulc_teleop.transport.messages.RecorderStatus`)
    every ``status_period`` and after each episode control, its last word
    ``failed`` when it stopped on an error.
    """

    def __init__(self, bus, recorder: Recorder, *, default_task: str = DEFAULT_TASK, command_timeout: float = 0.5,
                 status_period: float = 0.25):
        self.bus, self.recorder = bus, recorder
        self.default_task = default_task
        self.command_timeout = command_timeout
        self.status_period = status_period
        self.last_event = ""
        self._status_due = 0.0
        self.error: BaseException | None = None
        self.saved: list[int] = []
        self.skipped: dict[str, int] = {}  # states not recorded in the current episode, by reason
        self._wake = threading.Condition()
        # ("state" | "control", message) in arrival order, and ("dropped", count) where states overflowed it
        self._events: deque = deque()
        self._queued_states = 0
        self._images: dict[str, deque] = {camera: deque(maxlen=IMAGE_BACKLOG) for camera in F.CAMERA_TOPICS}
        self._commands: deque = deque(maxlen=256)  # ~5 s of 50 Hz commands
        self._status = None
        self._applied_status = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._next_t: float | None = None
        self._t0 = 0.0
        self._k = 0
        self._last_t = 0.0
        self._last_stamp = 0.0  # wall stamp of the state recorded last
        self._subscriptions = [
            bus.subscribe("state", self._on_state),
            bus.subscribe("episode", self._on_control),
            bus.subscribe("cmd", self._on_command),
            bus.subscribe("controller", self._on_status),
            *(bus.subscribe(topic, self._image_callback(camera)) for camera, topic in F.CAMERA_TOPICS.items()),
        ]

    # ---- bus callbacks (zenoh's thread) ------------------------------------------------------------------
    def _on_state(self, message) -> None:
        self._queue("state", message)

    def _on_control(self, message) -> None:
        self._queue("control", message)

    def _queue(self, kind: str, message) -> None:
        with self._wake:
            if kind == "state" and self._queued_states >= EVENT_BACKLOG:
                self._note_dropped_state()
                return
            self._queued_states += kind == "state"
            self._events.append((kind, message))
            self._wake.notify()

    def _note_dropped_state(self) -> None:
        """Count a state the full backlog could not take, in place: consecutive drops share one marker."""
        if self._events and self._events[-1][0] == "dropped":
            self._events[-1] = ("dropped", self._events[-1][1] + 1)
        else:
            self._events.append(("dropped", 1))

    def _on_command(self, message) -> None:
        self._commands.append(message)  # deque.append is atomic: no lock needed

    def _on_status(self, message) -> None:
        self._status = message

    def _image_callback(self, camera: str):
        def store(message) -> None:
            self._images[camera].append(message)  # deque.append is atomic: no lock needed

        return store

    # ---- thread -----------------------------------------------------------------------------------------
    def start(self) -> BusRecorder:
        self._thread = threading.Thread(target=self._run, name="bus-recorder", daemon=True)
        self._thread.start()
        return self

    def is_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def stop(self, timeout: float = 60.0) -> None:
        """Stop the thread and the subscriptions; an unfinished episode is discarded."""
        self._stop.set()
        with self._wake:
            self._wake.notify()
        self.join(timeout)
        for subscription in self._subscriptions:
            subscription.undeclare()
        self._subscriptions = []
        if self.is_alive():  # still saving: touching the episode from here would race it
            log.error("the recorder thread did not stop within %.0f s; the next session rolls back what it left", timeout)
        elif self.recorder.recording:
            log.warning("recorder stopped during an episode (%d frames): discarded", self.recorder.episode_frames)
            self.recorder.discard_episode()

    def wait_for_episodes(self, count: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while len(self.saved) < count and self.error is None and time.monotonic() < deadline:
            time.sleep(0.01)
        return len(self.saved) >= count

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                with self._wake:
                    self._wake.wait_for(lambda: self._events or self._stop.is_set(), min(0.2, self.status_period))
                    events = list(self._events)
                    self._events.clear()
                    self._queued_states = 0
                for kind, message in events:
                    if kind == "control":
                        self._handle(message)
                        self._publish_status()
                    elif not self.recorder.recording:
                        continue
                    elif kind == "dropped":
                        self._skip(f"the recorder fell over {EVENT_BACKLOG} states behind: states dropped", frames=message)
                    else:
                        self._sample(message)
                self._apply_status()
                if time.monotonic() >= self._status_due:
                    self._publish_status()
        except RecordingError as error:
            self.error = error
            log.error("%s", error)
        except Exception as error:  # noqa: BLE001 -- keep the reason for the caller
            self.error = error
            log.exception("bus recorder crashed")
        if self.error is not None:
            self.last_event = f"stopped: {self.error}"
            self._publish_status()

    def _publish_status(self) -> None:
        recorder = self.recorder
        self._status_due = time.monotonic() + self.status_period
        self.bus.publish("recorder", M.RecorderStatus(
            repo_id=recorder.repo_id, recording=recorder.recording and self.error is None,
            episode_frames=recorder.episode_frames if recorder.recording else 0, episodes=recorder.num_episodes,
            stamp=time.time(), last_event=self.last_event, failed=self.error is not None))

    def _event(self, message: str, *args, level: int = logging.INFO) -> None:
        """Log ``message % args`` and keep it as the newest thing the operator should know."""
        self.last_event = message % args
        log.log(level, "%s", self.last_event)

    def _apply_status(self) -> None:
        status = self._status
        if status is not None and status is not self._applied_status:
            self._applied_status = status
            self.recorder.set_controller_info({"name": status.name, "policy_version": status.policy_version})

    def _handle(self, control) -> None:
        recorder = self.recorder
        self._apply_status()
        if control.action == "start":
            if recorder.recording:
                self._event("episode start while recording: ignored", level=logging.WARNING)
                return
            task = (control.task or "").strip() or self.default_task  # a blank task box means the default
            self._start(task)
            self._event("episode started: %s", task)
        elif control.action == "stop":
            if not recorder.recording:
                self._event("episode stop while not recording: ignored", level=logging.WARNING)
                return
            if recorder.episode_frames == 0:
                recorder.discard_episode()
                reasons = "; ".join(self.skipped) or "no robot state arrived"
                self._event("episode stopped before any frame was recorded (%s): nothing saved", reasons,
                            level=logging.WARNING)
                return
            frames = recorder.episode_frames
            index = recorder.save_episode()
            self.saved.append(index)
            self._event("episode %d saved (%d frames, %.2f s to save)", index, frames, recorder.last_save_s)
        elif control.action == "discard":
            if recorder.recording:
                self._event("episode discarded (%d frames)", recorder.episode_frames)
                recorder.discard_episode()
        elif control.action in ("mark_success", "mark_failure"):
            try:
                recorder.mark(control.action == "mark_success")
            except RuntimeError as error:
                if isinstance(error, RecordingError):
                    raise
                self._event("%s ignored: %s", control.action, error, level=logging.WARNING)
                return
            self._event("last episode marked %s", control.action.removeprefix("mark_"))

    def _start(self, task: str) -> None:
        self.recorder.start_episode(task)
        self._next_t = None
        self.skipped = {}

    def _split_at_clock_reset(self, before: float, after: float) -> None:
        """The robot's clock went back (a simulator's reset pose): the robot jumped with it, so the
        frames before and after it are two episodes.  The one so far is saved; recording goes on."""
        for images in self._images.values():  # keep only the images taken on the new clock
            times = [image.time for image in images]
            restarts = [i for i in range(1, len(times)) if times[i] < times[i - 1]]
            # All on one clock (the thread fell behind the reset): the new clock's are those sent after the last frame.
            kept = list(images)[restarts[-1]:] if restarts else [image for image in images if image.stamp > self._last_stamp]
            images.clear()
            images.extend(kept)
        task = self.recorder.episode_task
        if self.recorder.episode_frames:
            index = self.recorder.save_episode()
            self.saved.append(index)
            self._event("robot time went back (%.3f s -> %.3f s, a reset pose): episode %d saved, recording goes on "
                        "in a new episode", before, after, index, level=logging.WARNING)
        else:
            self.recorder.discard_episode()
        self._start(task)

    def _command_at(self, stamp: float):
        """The newest command sent at or before ``stamp`` (wall clocks): the one in effect for that state."""
        return _newest_at_or_before(self._commands, "stamp", stamp)

    def _image_at(self, camera: str, t: float):
        """The camera's newest image taken at or before robot time ``t`` (None when there is none)."""
        return _newest_at_or_before(self._images[camera], "time", t)

    def _skip(self, reason: str, frames: int = 1) -> None:
        count = self.skipped.get(reason, 0)
        self.skipped[reason] = count + frames
        if count == 0:
            log.warning("frame not recorded: %s", reason)
        self.last_event = f"frame not recorded: {reason}"

    def _sample(self, state) -> None:
        t = state.time
        if self._next_t is not None and t < self._last_t:
            self._split_at_clock_reset(self._last_t, t)
        if self._next_t is not None and t < self._next_t - 1e-9:
            return
        left, right = self._image_at("head_left", t), self._image_at("head_right", t)
        if left is None or right is None:
            behind = all(self._images[camera] for camera in F.CAMERA_TOPICS)
            self._skip("no camera frame at or before the state's time: the recorder fell behind" if behind
                       else "no camera frames received yet")
            return
        latency = None
        command = self._command_at(state.stamp)
        if command is not None and state.stamp - command.stamp <= self.command_timeout:
            latency = state.stamp - command.operator_stamp
        try:
            self.recorder.add_frame(state, left.image, right.image, latency, camera_times=(left.time, right.time))
        except ValueError as error:
            self._skip(str(error))
            return
        self._last_t, self._last_stamp = t, state.stamp
        fps = self.recorder.fps
        if self._next_t is None:
            self._t0, self._k = t, 1
        else:
            # the next slot after t: skipped slots (a state gap) stay visible as a gap in robot time
            self._k = max(self._k + 1, math.floor((t - self._t0) * fps + 1e-6) + 1)
        self._next_t = self._t0 + self._k / fps


# ---- ulc-teleop record ---------------------------------------------------------------------------------------


def parse_size(text: str) -> tuple[int, int]:
    """``"320x240"`` -> (320, 240)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"image size must look like 320x240, got {text!r}") from None
    return F.checked_image_size((width, height))


def run_record(args) -> int:
    """``ulc-teleop record``: record from the bus in the foreground until Ctrl-C (or SIGTERM)."""
    import signal

    from ulc_teleop.transport.bus import Bus

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("lerobot").setLevel(logging.WARNING)  # it logs the codec choice at every (re)open
    root = Path(args.dataset_root) if args.dataset_root else default_root(args.repo_id)
    bus = Bus(connect=args.connect, listen=args.listen, robot=args.robot)  # first: a bad endpoint creates no dataset
    try:
        recorder = Recorder(root, args.repo_id, fps=args.fps, vcodec=args.vcodec,
                            image_size=parse_size(args.image_size) if args.image_size else None,
                            min_free_bytes=int(args.min_free_mb * 1024**2))
    except (ValueError, RecordingError) as error:
        bus.close()
        print(f"ulc-teleop record: {error}", file=sys.stderr)
        return 1

    def terminate(_signum, _frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    bus_recorder = BusRecorder(bus, recorder, default_task=args.task).start()
    log.info("recording into %s (%d episodes so far, %d fps, %dx%d, %s); episode control on %s; Ctrl-C to quit",
             root, recorder.num_episodes, recorder.fps, *recorder.image_size, recorder.vcodec, bus.key("episode"))
    try:
        while bus_recorder.is_alive():
            bus_recorder.join(0.5)
    except KeyboardInterrupt:
        log.info("stopping")
    finally:
        bus_recorder.stop()
        recorder.close()
        bus.close()
        signal.signal(signal.SIGTERM, previous)
    if bus_recorder.error is not None:
        print(f"ulc-teleop record: {bus_recorder.error}", file=sys.stderr)
        return 1
    log.info("%s holds %d episodes (%d saved now)", root, recorder.num_episodes, len(bus_recorder.saved))
    return 0


def add_record_arguments(parser) -> None:
    parser.add_argument("--dataset-root", metavar="DIR", help="the dataset directory (default datasets/<repo-id>); appended to if it exists")
    parser.add_argument("--repo-id", default=DEFAULT_REPO_ID, help="LeRobot repo id (a name only: nothing is pushed)")
    parser.add_argument("--fps", type=int, help="dataset fps (default 30, or the existing dataset's)")
    parser.add_argument("--image-size", metavar="WxH", help="stored camera size (default 320x240, or the existing dataset's)")
    parser.add_argument("--vcodec", help=f"video encoder (default {DEFAULT_VCODEC}, or the existing dataset's); e.g. libsvtav1, h264")
    parser.add_argument("--task", default=DEFAULT_TASK, help="task text for episodes started without one")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", help="zenoh endpoint to listen on (default loopback)")
    parser.add_argument("--robot", default="g1", help="robot name in the bus keys")
    parser.add_argument("--min-free-mb", type=float, default=DEFAULT_MIN_FREE_BYTES / 1024**2,
                        help="stop recording below this much free disk space")
