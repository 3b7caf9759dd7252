"""Choose MuJoCo's offscreen GL backend before mujoco is imported.

EGL (hardware where a GPU exists, Mesa's llvmpipe otherwise) is the fastest
offscreen path; OSMesa is the fallback when no EGL library is installed.  An
explicit ``MUJOCO_GL`` from the user always wins.  mujoco fixes its GL backend
when it is first imported, so ``import ulc_teleop`` must come before
``import mujoco`` in scripts that render (the package's own modules do).
"""

from __future__ import annotations

import ctypes
import os


def select_gl_backend() -> str:
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl" if _loadable("libEGL.so.1") else "osmesa"
    if os.environ["MUJOCO_GL"] == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return os.environ["MUJOCO_GL"]


def _loadable(library: str) -> bool:
    try:
        ctypes.CDLL(library)
    except OSError:
        return False
    return True
