"""The search: greedy forward selection, modified Fedorov exchange, the D-optimal relaxation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pincal.design.criteria import CRITERIA, DesignSpace, gains, inverse, objective, search_ridge
from pincal.exceptions import UsageError
from pincal.geometry.linalg import one_blas_thread
from pincal.io.progress import track

#: Candidates evaluated exactly per E or G step (the best by a cheap criterion).
SCREEN = 48


def _best(name: str, M: np.ndarray, pool: np.ndarray, space: DesignSpace) -> tuple[int, float]:
    """Best candidate of ``pool`` to add to ``M`` and the criterion it gives."""
    J = space.jacobians[pool]
    if name in ("E", "G") and pool.size > SCREEN:
        cheap = gains("D" if name == "E" else "I", M, J, space)
        top = np.argsort(-cheap, kind="stable")[:SCREEN]
        vals = gains(name, M, J[top], space)
        b = int(np.argmax(vals))
        return int(pool[top[b]]), float(vals[b])
    vals = gains(name, M, J, space)
    b = int(np.argmax(vals))
    return int(pool[b]), float(vals[b])


def _greedy(name: str, space: DesignSpace, k: int, ridge: np.ndarray, allowed: np.ndarray) -> list[int]:
    chosen: list[int] = []
    M = space.base + ridge
    for _ in track(range(k), f"design: greedy choice ({name})", unit="configuration"):
        pool = np.flatnonzero(allowed)
        full = np.linalg.matrix_rank(M - ridge) >= space.p if chosen or space.kept else False
        i, _ = _best(name if full else "D", M, pool, space)
        chosen.append(i)
        allowed[i] = False
        M = M + space.jacobians[i].T @ space.jacobians[i]
    return chosen


def _exchange(
    name: str, space: DesignSpace, chosen: list[int], ridge: np.ndarray, allowed: np.ndarray, max_passes: int
) -> tuple[list[int], list[float]]:
    """Modified Fedorov exchange; returns the set and the criterion after each accepted swap."""
    chosen = list(chosen)
    M = space.information(chosen) + ridge
    value = objective(name, M, space)
    history = [value]
    for npass in range(max_passes):
        swapped = False
        for slot in track(range(len(chosen)), f"design: exchange pass {npass + 1} ({name})", unit="slot"):
            j = chosen[slot]
            without = M - space.jacobians[j].T @ space.jacobians[j]
            pool = np.flatnonzero(allowed)
            if not pool.size:
                return chosen, history
            i, _ = _best(name, without, pool, space)
            M_new = space.information([*chosen[:slot], i, *chosen[slot + 1 :]]) + ridge
            new = objective(name, M_new, space)
            if new > value + 1e-10 * (1.0 + abs(value)):
                allowed[j], allowed[i] = True, False
                chosen[slot], M, value = i, M_new, new
                history.append(value)
                swapped = True
        if not swapped:
            break
    return chosen, history


def relaxation(space: DesignSpace, iterations: int = 300, tol: float = 1e-3) -> tuple[np.ndarray, float]:
    """Approximate D-optimal weights on the candidates and the bound on ``log det`` of one unit of weight.

    Multiplicative algorithm ``w_i <- w_i d_i / p`` (module docstring); stops when
    ``max d_i / p < 1 + tol``. Returns ``(w, log det M(w) + p log(max d / p))``: no design with
    total weight 1 has a larger ``log det``.
    """
    J, p = space.jacobians, space.p
    w = np.full(J.shape[0], 1.0 / J.shape[0])
    bound = float("inf")
    flat = J.reshape(-1, p)
    # the bar's total is the cap: the algorithm usually converges earlier and the bar just ends
    for _ in track(range(iterations), "design: relaxation (D-optimal weights)", unit="iteration"):
        Jw = (J * np.sqrt(w)[:, None, None]).reshape(-1, p)
        inv = inverse(Jw.T @ Jw)
        if inv is None:
            raise UsageError("the candidates do not identify the parameters")
        Minv, logdet = inv
        d = ((flat @ Minv) * flat).sum(axis=1).reshape(J.shape[0], -1).sum(axis=1)
        bound = min(bound, logdet + p * float(np.log(d.max() / p)))
        if d.max() / p < 1.0 + tol:
            break
        w = w * d / p
        w /= w.sum()
    return w, bound


@dataclass(frozen=True)
class Selection:
    """A chosen set and how the search got there.

    Attributes:
        indices: Chosen candidates (search order).
        criterion: The criterion.
        history: Criterion after the greedy start and after each accepted exchange (with the
            search's ridge), of the start that won.
        start: ``greedy`` or ``relaxation``.
        bound: Upper bound on ``log det M`` for ``K`` configurations (D without kept ones), or None.
    """

    indices: np.ndarray
    criterion: str
    history: np.ndarray
    start: str
    bound: float | None = None


def check_size(space: DesignSpace, k: int) -> None:
    """Refuse a ``k`` the candidates cannot give or that cannot identify the parameters.

    Raises:
        UsageError: More configurations than candidates, or too few rows.
    """
    n = len(space.candidates)
    if k < 1 or k > n:
        raise UsageError(f"--select {k}: choose between 1 and the {n} candidates (draw or give more candidates)")
    rows = space.kept_rows + k * space.rows
    if rows < space.p:
        need = -(-(space.p - space.kept_rows) // space.rows)
        raise UsageError(
            f"--select {k}: {k} configurations give {rows} rows, fewer than the {space.p} identifiable "
            f"parameters; select at least {need}"
        )


def select(space: DesignSpace, k: int, criterion: str = "D", max_passes: int = 20, relax: bool = True) -> Selection:
    """``k`` candidates maximising ``criterion`` (greedy, then exchange; module docstring).

    Raises:
        UsageError: Unknown criterion, or a ``k`` that :func:`check_size` refuses.
    """
    if criterion not in CRITERIA:
        raise UsageError(f"unknown criterion {criterion!r}: expected one of {', '.join(CRITERIA)}")
    check_size(space, k)
    # tall, narrow products (6 rows per candidate, p columns): OpenBLAS's threads make them many
    # times slower (20,000 candidates: 1.4 s against 0.11 s per relaxation step, busy machine)
    with one_blas_thread():
        return _select(space, k, criterion, max_passes, relax)


def _select(space: DesignSpace, k: int, criterion: str, max_passes: int, relax: bool) -> Selection:
    ridge = search_ridge(space) * np.eye(space.p)
    n = len(space.candidates)
    starts = [("greedy", _greedy(criterion, space, k, ridge, np.ones(n, dtype=bool)))]
    bound = None
    if criterion == "D" and not space.kept and relax:
        if "relaxation" not in space._cache:  # the same for every k
            space._cache["relaxation"] = relaxation(space)
        w, unit = space._cache["relaxation"]
        bound = space.p * float(np.log(k)) + unit
        starts.append(("relaxation", list(np.argsort(-w, kind="stable")[:k])))
    best: Selection | None = None
    for start, chosen in starts:
        allowed = np.ones(n, dtype=bool)
        allowed[chosen] = False
        final, history = _exchange(criterion, space, chosen, ridge, allowed, max_passes)
        if best is None or history[-1] > best.history[-1]:
            best = Selection(np.array(final, dtype=int), criterion, np.array(history), start, bound)
    assert best is not None
    return best


def random_sets(space: DesignSpace, k: int, rng: np.random.Generator, draws: int) -> list[np.ndarray]:
    """``draws`` uniform random subsets of ``k`` candidates."""
    n = len(space.candidates)
    return [rng.choice(n, size=k, replace=False) for _ in range(draws)]
