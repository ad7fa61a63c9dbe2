"""The block tasks: designs of four 3x3 blocks, played in Tetris or in pattern matching."""

from edison.tasks.blocks.design import BlockDesignTask
from edison.tasks.blocks.pattern import PatternEnv, PatternTask
from edison.tasks.blocks.tetris import TetrisEnv, TetrisTask

__all__ = ["BlockDesignTask", "PatternEnv", "PatternTask", "TetrisEnv", "TetrisTask"]
