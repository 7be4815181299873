"""Task modules (one per task) and the machinery they share."""

from haco_bench.tasks.base import TASKS, Task, TaskStatus, compiled_model, task_class
from haco_bench.tasks.spec import ComplianceSpec, TaskSpec, load_spec

__all__ = [
    "TASKS",
    "ComplianceSpec",
    "Task",
    "TaskSpec",
    "TaskStatus",
    "compiled_model",
    "load_spec",
    "task_class",
]
