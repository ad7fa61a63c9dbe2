"""Built-in design tasks; importing this package registers them with :func:`edison.core.task.register_task`."""

from edison.core.task import register_task
from edison.tasks.blocks import PatternTask, TetrisTask
from edison.tasks.robots.task import GapCrosserTask, Locomotion2DTask, Locomotion3DTask, SwimmerTask

register_task("tetris", TetrisTask)
register_task("pattern", PatternTask)
register_task("swimmer", SwimmerTask)
register_task("locomotion2d", Locomotion2DTask)
register_task("locomotion3d", Locomotion3DTask)
register_task("gapcrosser", GapCrosserTask)

__all__ = ["GapCrosserTask", "Locomotion2DTask", "Locomotion3DTask", "PatternTask", "SwimmerTask", "TetrisTask"]
