"""The six contact-rich tasks of the paper, their scenes, success criteria and scripted experts."""

from __future__ import annotations

from v2f.errors import ConfigError
from v2f.sim.tasks.base import REGION_NAMES, REGIONS, VARIANT_NAMES, Monitor, Task, TaskInstance
from v2f.sim.tasks.clean import CleanVaseExpert, CleanVaseTask, CleanWhiteboardExpert, CleanWhiteboardTask
from v2f.sim.tasks.expert import Expert, ExpertConfig
from v2f.sim.tasks.insertion import InsertionExpert, InsertTask, PlugTask
from v2f.sim.tasks.press import PressExpert, PressTask
from v2f.sim.tasks.stamp import StampExpert, StampTask

TASKS: dict[str, tuple[type[Task], type[Expert]]] = {
    "stamp": (StampTask, StampExpert),
    "plug": (PlugTask, InsertionExpert),
    "press": (PressTask, PressExpert),
    "insert": (InsertTask, InsertionExpert),
    "clean_whiteboard": (CleanWhiteboardTask, CleanWhiteboardExpert),
    "clean_vase": (CleanVaseTask, CleanVaseExpert),
}
TASK_NAMES = tuple(TASKS)


def make_task(name: str) -> Task:
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; choose one of {', '.join(TASK_NAMES)}")
    return TASKS[name][0]()


def make_expert(instance: TaskInstance, seed: int, config: ExpertConfig | None = None) -> Expert:
    import numpy as np

    return TASKS[instance.task][1](instance, np.random.default_rng([seed, 11]), config)


__all__ = [
    "REGIONS",
    "REGION_NAMES",
    "TASKS",
    "TASK_NAMES",
    "VARIANT_NAMES",
    "Expert",
    "ExpertConfig",
    "Monitor",
    "Task",
    "TaskInstance",
    "make_expert",
    "make_task",
]
