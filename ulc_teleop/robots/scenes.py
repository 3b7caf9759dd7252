"""Scenes the G1 stands in: a flat floor, and a tabletop with boxes and a shelf.

Scene objects collide with the world and with the robot's full collision
profile (contype WORLD, conaffinity WORLD|ROBOT), so hands push and squeeze
boxes and boxes rest on the table and on each other.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ulc_teleop.robots.g1.mjcf import ROBOT_BIT, WORLD_BIT

SCENES = ("flat", "tabletop")

_WOOD = (0.55, 0.4, 0.25, 1.0)
_BOX_COLOURS = ((0.85, 0.35, 0.2, 1.0), (0.2, 0.55, 0.85, 1.0), (0.3, 0.75, 0.35, 1.0))

# name: (half extents, mass kg, initial position)
TABLETOP_BOXES = {
    "box_small": ((0.05, 0.05, 0.05), 0.3, (0.55, 0.12, 0.80)),
    "box_medium": ((0.08, 0.12, 0.08), 0.8, (0.55, -0.12, 0.83)),
    "box_floor": ((0.1, 0.15, 0.1), 1.0, (0.45, 0.0, 0.1)),
}
TABLE_HEIGHT = 0.75
TABLE_POS = (0.65, 0.0)


def add_scene(spec: mujoco.MjSpec, scene: str) -> None:
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; choose one of {SCENES}")
    if scene == "tabletop":
        _add_tabletop(spec)


def _static_box(body, name, half, pos, rgba=_WOOD) -> None:
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=half, pos=pos, rgba=rgba,
                  contype=WORLD_BIT, conaffinity=WORLD_BIT | ROBOT_BIT)


def _add_tabletop(spec: mujoco.MjSpec) -> None:
    world = spec.worldbody
    x, y = TABLE_POS
    _static_box(world, "table_top", (0.3, 0.45, 0.02), (x + 0.1, y, TABLE_HEIGHT - 0.02))
    for i, (dx, dy) in enumerate(((-0.15, -0.4), (-0.15, 0.4), (0.35, -0.4), (0.35, 0.4))):
        _static_box(world, f"table_leg{i}", (0.02, 0.02, (TABLE_HEIGHT - 0.04) / 2), (x + dx, y + dy, (TABLE_HEIGHT - 0.04) / 2))
    for i, z in enumerate((0.4, 0.9, 1.3)):
        _static_box(world, f"shelf_board{i}", (0.2, 0.3, 0.015), (0.0, 0.9, z))
    for side in (-1, 1):
        _static_box(world, f"shelf_side{side + 1}", (0.2, 0.015, 0.68), (0.0, 0.9 + side * 0.31, 0.68))
    for (name, (half, mass, pos)), rgba in zip(TABLETOP_BOXES.items(), _BOX_COLOURS):
        body = world.add_body(name=name, pos=pos)
        body.add_freejoint(name=f"{name}_free")
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=half, rgba=rgba, mass=mass,
                      contype=WORLD_BIT, conaffinity=WORLD_BIT | ROBOT_BIT, friction=[0.9, 0.005, 0.0001])


def object_bodies(model: mujoco.MjModel) -> list[int]:
    """Bodies of the scene's movable objects (free joints not on the robot), in model order."""
    pelvis = model.body("pelvis").id
    return [int(model.jnt_bodyid[j]) for j in range(model.njnt)
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE and model.body_rootid[model.jnt_bodyid[j]] != pelvis]


def object_qpos_addresses(model: mujoco.MjModel) -> np.ndarray:
    """qpos index of each movable object's 7 pose values, shape (objects, 7)."""
    starts = [model.jnt_qposadr[model.body_jntadr[b]] for b in object_bodies(model)]
    return np.array([np.arange(a, a + 7) for a in starts], dtype=int).reshape(-1, 7)
