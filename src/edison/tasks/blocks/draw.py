"""Frames of the block games: the design's picture above the board or grid of the episode.

A frame is a white picture with the design (:meth:`~edison.tasks.blocks.design.BlockDesignTask.render_design`)
at the top and the game's cells below it, both centred, with a white band above them where a
caption (``edison show``'s step and return) does not cover either.
"""

from __future__ import annotations

import numpy as np

_WHITE = (255, 255, 255)
_FRAME_MARGIN = 8
_CAPTION_PX = 22  # room above the design for a caption
_GRID_LINE = (120, 120, 120)

#: Cell colours of a Tetris board: empty, placed earlier, then one per block of the design.
BOARD_COLOURS = np.array(
    [(236, 236, 236), (110, 120, 140), (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40)], dtype=np.uint8
)
#: Cell colours of a pattern grid: empty, target still missing, target built, built outside the target.
PATTERN_COLOURS = np.array([(236, 236, 236), (200, 228, 200), (44, 160, 44), (214, 39, 40)], dtype=np.uint8)


def grid(cells: np.ndarray, colours: np.ndarray, cell_px: int) -> np.ndarray:
    """``cells`` int ``[R, C]`` (indices into ``colours [K, 3]``, row 0 at the top) drawn as a
    grid of ``cell_px`` squares with 1-px lines."""
    rows, cols = cells.shape
    step = cell_px + 1
    img = np.empty((rows * step + 1, cols * step + 1, 3), dtype=np.uint8)
    img[:] = _GRID_LINE
    colours = np.asarray(colours, dtype=np.uint8)
    for r in range(rows):
        for c in range(cols):
            img[1 + r * step : (r + 1) * step, 1 + c * step : (c + 1) * step] = colours[cells[r, c]]
    return img


def stack(top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
    """``top`` above ``bottom``, both centred, on white with margins and the caption band on top."""
    m, c = _FRAME_MARGIN, _CAPTION_PX
    w = max(top.shape[1], bottom.shape[1]) + 2 * m
    h = c + top.shape[0] + bottom.shape[0] + 2 * m
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = _WHITE
    for y, part in ((c, top), (c + m + top.shape[0], bottom)):
        x = (w - part.shape[1]) // 2
        img[y : y + part.shape[0], x : x + part.shape[1]] = part
    return img


def board_frame(design: np.ndarray, board: np.ndarray, before: np.ndarray, piece: int) -> np.ndarray:
    """A Tetris frame: ``design`` (the design's picture) above ``board`` (bool ``[H, W]``, row 0 at
    the bottom), its cells filled earlier grey and those filled since ``before`` in the colour of
    block ``piece``; cells are at most 20 px, at least 6."""
    cells = board.astype(np.int64)  # 0 empty, 1 placed earlier
    cells[board & ~before] = 2 + int(piece) % (len(BOARD_COLOURS) - 2)
    cell_px = max(6, min(20, 240 // max(board.shape)))
    return stack(design, grid(cells[::-1], BOARD_COLOURS, cell_px))  # row 0 at the bottom of the picture


def pattern_frame(design: np.ndarray, built: np.ndarray, target: np.ndarray) -> np.ndarray:
    """A pattern frame: ``design`` above the ``S x S`` grid (``built`` and ``target`` bool ``[S, S]``):
    target cells built green, target cells still missing pale, cells built outside the target red;
    cells are at most 32 px, at least 8."""
    s = built.shape[0]
    cells = np.zeros(built.shape, dtype=np.int64)
    cells[target & ~built] = 1
    cells[target & built] = 2
    cells[built & ~target] = 3
    return stack(design, grid(cells, PATTERN_COLOURS, max(8, min(32, 240 // s))))
