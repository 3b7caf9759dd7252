"""Recording LeRobot datasets from the teleop bus, and checking them.

:mod:`features` defines the dataset schema, :mod:`recorder` writes episodes
crash-safely (:class:`Recorder`, :class:`BusRecorder`), :mod:`check` loads a
dataset back and reports on it (``ulc-teleop dataset check``).
"""

from ulc_teleop.recording.recorder import (
    BusRecorder,
    DiskFullError,
    Recorder,
    RecordingError,
    default_root,
    read_sidecar,
    recover,
)

__all__ = ["BusRecorder", "DiskFullError", "Recorder", "RecordingError", "default_root", "read_sidecar", "recover"]
