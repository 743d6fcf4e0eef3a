"""Spatial index over submap DR centres (xy): a uniform hash grid, O(1) insert, query cost set by local density.

The cost of a query depends on the cells the search disc covers and the submaps in them, not on how many
submaps the mission holds, so it stays flat as the mission grows.
"""
from __future__ import annotations

import math
from collections import defaultdict

import numpy as np


class CentreIndex:
    """Submap ids hashed by the xy cell of their DR centre; ids are ints, added once each."""

    def __init__(self, cell_m: float = 100.0):
        if not (cell_m > 0 and math.isfinite(cell_m)):
            raise ValueError(f"cell_m must be positive and finite, got {cell_m}")
        self.cell_m = float(cell_m)
        self._cells: dict[tuple[int, int], list[int]] = defaultdict(list)
        self._xy: dict[int, tuple[float, float]] = {}

    def __len__(self) -> int:
        return len(self._xy)

    def __contains__(self, submap_id: int) -> bool:
        return submap_id in self._xy

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        return math.floor(x / self.cell_m), math.floor(y / self.cell_m)

    def add(self, submap_id: int, centre_xy) -> None:
        """Insert one submap centre (2,) (x, y in the odom frame)."""
        x, y = _xy(centre_xy)
        if submap_id in self._xy:
            raise ValueError(f"submap id {submap_id} is already indexed")
        self._xy[submap_id] = (x, y)
        self._cells[self._cell(x, y)].append(submap_id)

    def centre(self, submap_id: int) -> tuple[float, float]:
        return self._xy[submap_id]

    def query(self, centre_xy, radius: float, exclude: set[int] | frozenset[int] = frozenset()) -> list[int]:
        """Ids whose centre lies within ``radius`` (xy) of ``centre_xy``, sorted, minus ``exclude``."""
        x, y = _xy(centre_xy)
        if not (radius >= 0 and math.isfinite(radius)):
            raise ValueError(f"radius must be >= 0 and finite, got {radius}")
        r2 = radius * radius
        (i0, j0), (i1, j1) = self._cell(x - radius, y - radius), self._cell(x + radius, y + radius)
        out = []
        if (i1 - i0 + 1) * (j1 - j0 + 1) > len(self._cells):  # huge radius: scan occupied cells instead
            cells = [c for c in self._cells if i0 <= c[0] <= i1 and j0 <= c[1] <= j1]
        else:
            cells = [(i, j) for i in range(i0, i1 + 1) for j in range(j0, j1 + 1)]
        for c in cells:
            for sid in self._cells.get(c, ()):
                cx, cy = self._xy[sid]
                if (cx - x) ** 2 + (cy - y) ** 2 <= r2 and sid not in exclude:
                    out.append(sid)
        return sorted(out)


def brute_force_query(ids, centres_xy, centre_xy, radius: float, exclude=frozenset()) -> list[int]:
    """Naive reference twin of :meth:`CentreIndex.query`: ids (M,), centres_xy (M, 2)."""
    c = np.asarray(centres_xy, dtype=float).reshape(-1, 2)
    d2 = np.sum((c - np.asarray(centre_xy, dtype=float).reshape(2)) ** 2, axis=1)
    return sorted(int(i) for i, d in zip(ids, d2) if d <= radius * radius and int(i) not in exclude)


def _xy(centre_xy) -> tuple[float, float]:
    a = np.asarray(centre_xy, dtype=float).reshape(-1)
    if a.shape[0] < 2 or not np.all(np.isfinite(a[:2])):
        raise ValueError(f"centre must be a finite (x, y), got {centre_xy!r}")
    return float(a[0]), float(a[1])
