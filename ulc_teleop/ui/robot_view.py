"""The G1 in the browser: the project's primitive shapes, posed from RobotState.

Every visual :data:`~ulc_teleop.robots.g1.geometry.SHAPES` entry becomes one
instance of a batched mesh per primitive kind (box, sphere, cylinder; a
capsule is a cylinder plus two end spheres), so the whole robot is three
scene nodes.  Each update puts the state's joint angles and base pose into a
local MjModel/MjData, runs ``mj_kinematics`` for the body poses, composes them
with the shapes' fixed offsets (vectorised) and sends the three nodes' instance
poses in one ``server.atomic()`` block: one message batch per update, applied
by the browser in a single frame.

Scene objects (table, shelf, boxes) are drawn from the same scene model; the
movable ones (boxes) follow the ``object_poses`` the simulator puts in each
state, and are sent only when they moved.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np
import viser

from ulc_teleop.controller.frames import quat_mul, yaw_of
from ulc_teleop.robots.g1.description import DEFAULT_PELVIS_HEIGHT, FOOT_BODIES
from ulc_teleop.robots.g1.geometry import SHAPES, Shape
from ulc_teleop.robots.g1.mjcf import build_model
from ulc_teleop.robots.mujoco_backend import ModelIndex
from ulc_teleop.robots.scenes import object_bodies, object_qpos_addresses
from ulc_teleop.transport.messages import RobotState

# ----------------------------------------------------------------------------- unit meshes


def unit_box() -> tuple[np.ndarray, np.ndarray]:
    """Half extents 1 (scale by the MuJoCo half sizes); 4 vertices per face for flat normals."""
    vertices, faces = [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            normal = np.zeros(3)
            normal[axis] = sign
            u = np.roll(normal, 1)
            v = np.cross(normal, u)
            base = len(vertices)
            vertices += [normal - u - v, normal + u - v, normal + u + v, normal - u + v]
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return np.array(vertices, np.float32), np.array(faces, np.uint32)


def unit_sphere(rings: int = 12, sectors: int = 20) -> tuple[np.ndarray, np.ndarray]:
    theta = np.linspace(0.0, np.pi, rings + 1)[:, None]
    phi = np.linspace(0.0, 2 * np.pi, sectors, endpoint=False)[None, :]
    vertices = np.stack(np.broadcast_arrays(np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)), -1)
    i, j = np.meshgrid(np.arange(rings), np.arange(sectors), indexing="ij")
    a, b = i * sectors + j, (i + 1) * sectors + j
    c, d = (i + 1) * sectors + (j + 1) % sectors, i * sectors + (j + 1) % sectors
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return vertices.reshape(-1, 3).astype(np.float32), faces.astype(np.uint32)


def unit_cylinder(sectors: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Radius 1, z from -1 to 1 (scale by radius, radius, half-length); caps with their own vertices."""
    phi = np.linspace(0.0, 2 * np.pi, sectors, endpoint=False)
    ring = np.stack([np.cos(phi), np.sin(phi), np.zeros(sectors)], -1)
    bottom, top = ring + [0, 0, -1], ring + [0, 0, 1]
    vertices = np.concatenate([bottom, top, bottom, top, [[0, 0, -1], [0, 0, 1]]])
    j, k = np.arange(sectors), (np.arange(sectors) + 1) % sectors
    n = sectors
    side = np.concatenate([np.stack([j, k, n + k], -1), np.stack([j, n + k, n + j], -1)])
    centre_bottom, centre_top = 4 * n, 4 * n + 1
    caps = np.concatenate([np.stack([np.full(n, centre_bottom), 2 * n + k, 2 * n + j], -1),
                           np.stack([np.full(n, centre_top), 3 * n + j, 3 * n + k], -1)])
    return vertices.astype(np.float32), np.concatenate([side, caps]).astype(np.uint32)


MESHES = {"box": unit_box(), "sphere": unit_sphere(), "cylinder": unit_cylinder()}

# ----------------------------------------------------------------------------- quaternions


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(q, np.float64))
    return mat.reshape(3, 3) @ v


# ----------------------------------------------------------------------------- instances


@dataclass
class Instances:
    """One primitive kind's instances: parent body, fixed pose in the body frame, scale, colour."""

    body: np.ndarray  # (N,) body ids
    pos: np.ndarray  # (N, 3)
    quat: np.ndarray  # (N, 4)
    scale: np.ndarray  # (N, 3)
    rgb: np.ndarray  # (N, 3) uint8


def shape_instances(shapes: tuple[Shape, ...], model: mujoco.MjModel) -> dict[str, Instances]:
    rows: dict[str, list] = {kind: [] for kind in MESHES}
    for shape in shapes:
        if not shape.visual:
            continue
        body, pos, quat = model.body(shape.body).id, np.array(shape.pos), np.array(shape.quat)
        rgb = np.round(np.array(shape.rgba[:3]) * 255).astype(np.uint8)
        if shape.kind in ("box", "sphere"):
            size = shape.size if shape.kind == "box" else shape.size * 3
            rows[shape.kind].append((body, pos, quat, size, rgb))
        elif shape.kind in ("cylinder", "capsule"):
            radius, half = shape.size
            rows["cylinder"].append((body, pos, quat, (radius, radius, half), rgb))
            if shape.kind == "capsule":
                axis = quat_rotate(quat, np.array([0.0, 0.0, half]))
                for end in (pos + axis, pos - axis):
                    rows["sphere"].append((body, end, quat, (radius,) * 3, rgb))
        else:
            raise ValueError(f"unknown shape kind {shape.kind!r}")
    return {
        kind: Instances(*(np.array([row[k] for row in items], dtype=dtype) for k, dtype in
                          enumerate((np.int64, np.float64, np.float64, np.float32, np.uint8))))
        for kind, items in rows.items() if items
    }


# ----------------------------------------------------------------------------- the view


class RobotView:
    """Draws the G1 (and its scene) into a viser server and poses it from RobotState."""

    def __init__(self, server: viser.ViserServer, scene: str = "flat", name: str = "/g1"):
        self.server = server
        self.model = build_model("full", scene)
        self.data = mujoco.MjData(self.model)
        self._qpos = ModelIndex.of(self.model).qpos
        self._feet = np.array([self.model.body(b).id for b in FOOT_BODIES])
        self._pelvis = self.model.body("pelvis").id
        self.instances = shape_instances(SHAPES, self.model)
        self.updates = 0
        self.rate = 0.0  # updates per second, measured over the last second
        self._rate_window: list[float] = []
        self._add_scene_objects()
        # Created in the default standing pose, so a browser shows the robot even before the first update.
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("default").id)
        mujoco.mj_kinematics(self.model, self.data)
        self.handles = {}
        for kind, inst in self.instances.items():
            positions, wxyzs = self._poses(inst)
            self.handles[kind] = server.scene.add_batched_meshes_simple(
                f"{name}/{kind}", *MESHES[kind], batched_wxyzs=wxyzs, batched_positions=positions,
                batched_scales=inst.scale, batched_colors=inst.rgb, lod="off",
                flat_shading=kind == "box", material="standard", cast_shadow=True, receive_shadow=True,
            )

    def _add_scene_objects(self) -> None:
        """Every non-robot box geom (table, shelf, boxes at their start poses); keeps handles to the movable ones."""
        model, data = self.model, self.data
        mujoco.mj_kinematics(model, data)  # qpos0: free boxes at their initial positions
        movable = set(object_bodies(model))
        self._object_qpos = object_qpos_addresses(model)
        self._object_geoms: list[tuple[int, viser.BoxHandle]] = []
        self._object_pose_sent = np.full(self._object_qpos.size, np.nan)
        for geom in range(model.ngeom):
            if model.body_rootid[model.geom_bodyid[geom]] == self._pelvis or model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_BOX:
                continue
            handle = self.server.scene.add_box(
                f"/scene/{model.geom(geom).name or geom}", color=tuple(int(c * 255) for c in model.geom_rgba[geom][:3]),
                dimensions=tuple(2 * model.geom_size[geom]), wxyz=_geom_quat(data, geom), position=data.geom_xpos[geom].copy(),
            )
            if model.geom_bodyid[geom] in movable:
                self._object_geoms.append((geom, handle))

    # ---- posing ----------------------------------------------------------------------------------

    def set_state(self, state: RobotState) -> None:
        """Forward kinematics of the state: base pose (simulator truth, or the pelvis IMU at the measured
        root height) + joints."""
        qpos = self.data.qpos
        height = state.root_height if state.root_height is not None else DEFAULT_PELVIS_HEIGHT
        qpos[0:3] = state.base_pos if state.base_pos is not None else (0.0, 0.0, height)
        qpos[3:7] = state.base_quat if state.base_quat is not None else state.pelvis_quat
        qpos[self._qpos] = state.q
        if state.object_poses is not None and state.object_poses.size == self._object_qpos.size:
            qpos[self._object_qpos.ravel()] = state.object_poses
        mujoco.mj_kinematics(self.model, self.data)

    def update(self, state: RobotState, extra=None) -> None:
        """Pose the robot from ``state``; ``extra()`` runs inside the same atomic block (e.g. frames that follow the robot)."""
        self.set_state(state)
        with self.server.atomic():
            self._send()
            if extra is not None:
                extra()
        self.updates += 1
        now = time.perf_counter()
        self._rate_window.append(now)
        while self._rate_window[0] < now - 1.0:
            self._rate_window.pop(0)
        self.rate = (len(self._rate_window) - 1) / max(now - self._rate_window[0], 1e-9) if len(self._rate_window) > 1 else 0.0

    def _poses(self, inst: Instances) -> tuple[np.ndarray, np.ndarray]:
        """World (positions, wxyzs) of a kind's instances: body pose (from the last kinematics) ∘ fixed offset."""
        mats = self.data.xmat[inst.body].reshape(-1, 3, 3)
        positions = self.data.xpos[inst.body] + np.einsum("nij,nj->ni", mats, inst.pos)
        return positions.astype(np.float32), quat_mul(self.data.xquat[inst.body], inst.quat).astype(np.float32)

    def _send(self) -> None:
        for kind, inst in self.instances.items():
            handle = self.handles[kind]
            handle.batched_positions, handle.batched_wxyzs = self._poses(inst)
        object_pose = self.data.qpos[self._object_qpos.ravel()]
        if self._object_geoms and not np.allclose(object_pose, self._object_pose_sent, atol=1e-3):
            for geom, handle in self._object_geoms:
                handle.position, handle.wxyz = self.data.geom_xpos[geom].copy(), _geom_quat(self.data, geom)
            self._object_pose_sent = object_pose.copy()

    # ---- frames for the operator -------------------------------------------------------------------

    def pelvis_ground_frame(self) -> tuple[np.ndarray, float]:
        """Ground point under the pelvis and the pelvis heading (yaw): the retargeter's robot frame."""
        pos = self.data.xpos[self._pelvis].copy()
        pos[2] = 0.0
        return pos, float(yaw_of(self.data.xquat[self._pelvis]))

    def feet_frame(self) -> tuple[np.ndarray, float]:
        """Midpoint of the feet on the ground and their mean heading: moves with the steps, not the hips."""
        pos = self.data.xpos[self._feet].mean(axis=0)
        pos[2] = 0.0
        forward = sum(self.data.xmat[f].reshape(3, 3)[:, 0] for f in self._feet)
        return pos, float(np.arctan2(forward[1], forward[0]))


def _geom_quat(data: mujoco.MjData, geom: int) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, data.geom_xmat[geom])
    return quat
