"""The zenoh message bus between teleop, controller, simulator and recorder."""
