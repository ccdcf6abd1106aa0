"""The measuring order: nearest neighbour, then 2-opt, in joint space."""

from __future__ import annotations

import numpy as np


def path_length(q: np.ndarray) -> float:
    """Sum of ``max_j |q_{k+1, j} - q_{k, j}|`` along the rows of ``q`` [rad or m]."""
    return float(np.abs(np.diff(q, axis=0)).max(axis=1).sum()) if len(q) > 1 else 0.0


def order_path(q: np.ndarray, start: np.ndarray | None = None, passes: int = 50) -> np.ndarray:
    """Measuring order of the configurations ``q``: nearest neighbour, then 2-opt.

    The distance of two configurations is ``max_j |dq_j|``, the time of a synchronous
    point-to-point move at equal joint speeds. The path is open; it starts at the configuration
    nearest to ``start`` (e.g. the robot's home or the last configuration measured), or at the
    first one. 2-opt reverses a segment whenever that shortens the path, until no reversal does.

    Returns:
        The order, a permutation of ``range(len(q))``.
    """
    n = q.shape[0]
    if n < 3:
        return np.arange(n)
    D = np.abs(q[:, None, :] - q[None, :, :]).max(axis=2)
    first = 0 if start is None else int(np.argmin(np.abs(q - start).max(axis=1)))
    order, left = [first], set(range(n)) - {first}
    while left:
        last = order[-1]
        nxt = min(left, key=lambda j: (D[last, j], j))
        order.append(nxt)
        left.remove(nxt)
    o = np.array(order)
    for _ in range(passes):
        better = False
        for a in range(1, n - 1):
            # reverse o[a..b]: edges (a-1, a) and (b, b+1) become (a-1, b) and (a, b+1)
            ends = np.arange(a + 1, n)
            after = np.append(o[ends[:-1] + 1], -1)
            old = D[o[a - 1], o[a]] + np.where(after >= 0, D[o[ends], after], 0.0)
            new = D[o[a - 1], o[ends]] + np.where(after >= 0, D[o[a], after], 0.0)
            gain = old - new
            k = int(np.argmax(gain))
            if gain[k] > 1e-12:
                o[a : ends[k] + 1] = o[a : ends[k] + 1][::-1]
                better = True
        if not better:
            break
    return o
