"""The 3D robot view: movable scene objects follow the simulator's poses on the bus."""

from __future__ import annotations

import numpy as np
import viser

from ulc_teleop.app.robot_node import NodeConfig, RobotNode
from ulc_teleop.controller.baseline import BaselineController
from ulc_teleop.robots.mujoco_backend import MujocoG1
from ulc_teleop.transport.bus import Bus
from ulc_teleop.ui.robot_view import RobotView


def test_pushed_box_moves_in_the_view():
    robot = MujocoG1(scene="tabletop")
    robot.connect()
    box = robot.model.body("box_small").id
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        view = RobotView(server, scene="tabletop")
        with Bus() as bus:
            states = bus.latest("state")
            node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=0.0))
            robot.data.qpos[robot.model.jnt_qposadr[robot.model.body_jntadr[box]]] += 0.2  # shove the small box 20 cm along x
            node.tick()
            state = states.wait(5.0)
            node.close()
        assert state is not None and state.object_poses.shape == (21,)
        view.update(state)
        handles = {server_geom: handle for server_geom, handle in view._object_geoms}
        small = handles[view.model.geom("box_small").id]
        np.testing.assert_allclose(small.position, robot.data.xpos[box], atol=1e-3)
        np.testing.assert_allclose(small.position[0], 0.55 + 0.2, atol=0.01)
    finally:
        server.stop()
        robot.disconnect()
