"""Built-in design tasks.

Each is installed as an entry point of group ``edison.tasks`` (see ``pyproject.toml``), so every
process finds it by name; importing this package also registers them in this process. The task
modules are imported only when a task is built (the robots pull in MuJoCo and torch_geometric).
"""

from __future__ import annotations

import importlib
from typing import Any

from edison.core.task import register_task

BUILTIN = {
    "tetris": "edison.tasks.blocks.tetris:TetrisTask",
    "pattern": "edison.tasks.blocks.pattern:PatternTask",
    "swimmer": "edison.tasks.robots.task:SwimmerTask",
    "locomotion2d": "edison.tasks.robots.task:Locomotion2DTask",
    "locomotion3d": "edison.tasks.robots.task:Locomotion3DTask",
    "gapcrosser": "edison.tasks.robots.task:GapCrosserTask",
}
_CLASSES = {path.rpartition(":")[2]: path for path in BUILTIN.values()}


def _load(path: str) -> Any:
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


def _lazy(path: str):
    def factory(**kwargs: Any):
        return _load(path)(**kwargs)

    factory.__qualname__ = factory.__name__ = path.rpartition(":")[2]
    factory.task_class = lambda: _load(path)  # for the argument check, without building
    return factory


for _name, _path in BUILTIN.items():
    register_task(_name, _lazy(_path))


def __getattr__(name: str) -> Any:  # ``from edison.tasks import TetrisTask`` without eager imports
    if name in _CLASSES:
        return _load(_CLASSES[name])
    raise AttributeError(f"module 'edison.tasks' has no attribute {name!r}")


__all__ = ["BUILTIN", *sorted(_CLASSES)]
