"""Oriented boxes of road users (the twin's overlap checks, parking and the run log draw them)."""

from __future__ import annotations

import numpy as np


def box_corners(x, y, heading, length, width) -> np.ndarray:
    """(n, 4, 2) corners of oriented boxes (heading in radians), counter-clockwise."""
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = 0.5 * length, 0.5 * width
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], float)
    dx = local[None, :, 0] * hl[:, None]
    dy = local[None, :, 1] * hw[:, None]
    return np.stack([x[:, None] + c[:, None] * dx - s[:, None] * dy, y[:, None] + s[:, None] * dx + c[:, None] * dy], axis=-1)
