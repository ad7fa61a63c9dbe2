"""edison: automated design and control with reinforcement learning (EDiSon)."""

from edison.core.task import (
    ControlEnv,
    DesignError,
    DesignTask,
    RenderError,
    RenderUnavailable,
    StepResult,
    make_task,
    register_task,
    task_names,
)

__all__ = [
    "ControlEnv",
    "DesignError",
    "DesignTask",
    "RenderError",
    "RenderUnavailable",
    "StepResult",
    "make_task",
    "register_task",
    "task_names",
]
__version__ = "0.1.0"
