"""Headless scripted tasks: scripted operators that drive the live command pipeline and record LeRobot episodes."""

from ulc_teleop.tasks.scripted import TASKS, Outcome, SceneInit, Task, get_task, list_tasks

__all__ = ["TASKS", "Outcome", "SceneInit", "Task", "get_task", "list_tasks"]
