"""Built-in design tasks; importing this package registers them with :func:`edison.core.task.register_task`."""

from edison.core.task import register_task
from edison.tasks.blocks import PatternTask, TetrisTask

register_task("tetris", TetrisTask)
register_task("pattern", PatternTask)

__all__ = ["PatternTask", "TetrisTask"]
