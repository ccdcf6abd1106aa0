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


def packed_information(space: DesignSpace) -> np.ndarray:
    """Each candidate's information ``J_i^T J_i``, its upper triangle packed: shape ``(n, p (p + 1) / 2)``.

    Off-diagonal entries count twice, so that ``A @ pack(X)`` is ``<J_i^T J_i, X>`` (Frobenius)
    for a symmetric ``X`` (:func:`_pack`); computed once per design space (cached).
    """
    A = space._cache.get("packed")
    if A is None:
        J, p = space.jacobians, space.p
        iu = np.triu_indices(p)
        twice = np.where(iu[0] == iu[1], 1.0, 2.0)
        A = np.empty((J.shape[0], iu[0].size))
        for s in range(0, J.shape[0], 2048):
            Js = J[s : s + 2048]
            A[s : s + 2048] = np.einsum("nrp,nrq->npq", Js, Js)[:, iu[0], iu[1]] * twice
        space._cache["packed"] = A
    return A


def _pack(X: np.ndarray) -> np.ndarray:
    """The upper triangle of a symmetric ``X``, in :func:`packed_information`'s order."""
    return X[np.triu_indices(X.shape[0])]


def _unpack(x: np.ndarray, p: int) -> np.ndarray:
    """The symmetric ``p x p`` matrix whose upper triangle, off-diagonals doubled, is ``x``."""
    iu = np.triu_indices(p)
    X = np.zeros((p, p))
    X[iu] = x
    return 0.5 * (X + X.T)


#: Condition number of ``S = I - J_j M^-1 J_j^T`` above which an exchange step takes every exact gain.
WELL_CONDITIONED = 1e6
#: Candidates whose exact D gain is computed first in an exchange step (the best by the bound).
FIRST = 64


def _largest(x: np.ndarray, k: int) -> np.ndarray:
    """Indices of (up to) the ``k`` largest entries of ``x``, in no particular order."""
    return np.arange(x.size) if x.size <= k else np.argpartition(-x, k)[:k]


class _Downdates:
    """The exchange's D steps: the best candidate to add to ``W = M - J_j^T J_j`` without every exact gain.

    For the current set's ``M`` (changed only by an accepted swap) every candidate's
    ``log det C_i``, ``C_i = I + J_i M^-1 J_i^T``, is computed once. Taking slot ``j`` out gives
    (Woodbury, ``X_i = J_i M^-1 J_j^T``, ``S = I - J_j M^-1 J_j^T``)
    ``J_i W^-1 J_i^T = (C_i - I) + X_i S^-1 X_i^T``, so (``log(1 + x) <= x``, ``C_i^-1 <= I``)::

        log det(I + J_i W^-1 J_i^T) <= log det C_i + tr(C_i^-1 X_i S^-1 X_i^T) <= log det C_i + tr(X_i S^-1 X_i^T)

    one product ``J M^-1 J_j^T`` per step instead of one ``J W^-1`` per candidate. The exact gains
    (:func:`gains`) of the :data:`FIRST` candidates with the largest bounds give a value that the
    best reaches; every candidate whose bound reaches it gets its exact gain, and the first best
    in pool order is the one the exact gains of the whole pool choose.
    """

    def __init__(self, space: DesignSpace):
        self.space = space
        self.M: np.ndarray | None = None

    def _refresh(self, M: np.ndarray) -> None:
        inv = inverse(M)
        assert inv is not None
        J = self.space.jacobians
        n, r, p = J.shape
        Y = (J.reshape(-1, p) @ inv[0]).reshape(n, r, p)
        C = Y @ J.transpose(0, 2, 1) + np.eye(r)
        self.M, self.Minv = M.copy(), inv[0]
        self.logdet = np.linalg.slogdet(C)[1]

    def best(self, M: np.ndarray, W: np.ndarray, j: int, pool: np.ndarray) -> int:
        """The candidate of ``pool`` (ascending) that :func:`_best` picks for ``W``, slot ``j`` taken out of ``M``."""
        if self.M is None or not np.array_equal(M, self.M):
            self._refresh(M)
        space = self.space
        J, p, r = space.jacobians, space.p, space.rows
        V = self.Minv @ J[j].T
        S = np.eye(r) - J[j] @ V
        if np.linalg.cond(S) > WELL_CONDITIONED:  # slot j alone informs a direction: W near singular
            return _best("D", W, pool, space)[0]
        X = (J.reshape(-1, p) @ V).reshape(-1, r, r)
        XS = (X.reshape(-1, r) @ np.linalg.inv(S)).reshape(X.shape)  # X_i S^-1 (S symmetric)
        extra = (X * XS).sum(axis=(1, 2))
        logdet_w = inverse(W)
        if logdet_w is None:
            return _best("D", W, pool, space)[0]
        upper = (logdet_w[1] + self.logdet + (1.0 + 1e-6) * np.maximum(extra, 0.0))[pool]  # rounding slack
        first = np.sort(pool[_largest(upper, FIRST)])
        reach = float(gains("D", W, J[first], space).max())
        keep = pool[upper >= reach - 1e-8 * (1.0 + abs(reach))]
        if not keep.size:  # rounding beat the bound: every exact gain then
            return _best("D", W, pool, space)[0]
        vals = gains("D", W, J[keep], space)
        return int(keep[int(np.argmax(vals))])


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


def _lazy_d(M: np.ndarray, pool: np.ndarray, space: DesignSpace, previous: np.ndarray) -> int:
    """:func:`_best` for D when ``M`` only grew since the gains ``previous`` (``log det C_i``, all candidates).

    A larger ``M`` lowers every ``log det(I + J_i M^-1 J_i^T)``: the previous values bound the new
    ones (lazy greedy). The exact gains of the :data:`FIRST` largest bounds give a value the best
    reaches; the candidates whose bound reaches it get their exact gains (as over the whole pool).
    The new exact values replace the bounds in ``previous``.
    """
    logdet = inverse(M)
    assert logdet is not None
    J = space.jacobians
    upper = previous[pool]
    first = np.sort(pool[_largest(upper, FIRST)])
    exact = gains("D", M, J[first], space) - logdet[1]
    previous[first] = exact
    reach = float(exact.max())
    keep = pool[upper >= reach - 1e-8 * (1.0 + abs(reach))]
    if not keep.size:  # rounding beat the bound: every exact gain then
        keep = pool
    vals = gains("D", M, J[keep], space)
    previous[keep] = vals - logdet[1]
    return int(keep[int(np.argmax(vals))])


def _greedy(name: str, space: DesignSpace, k: int, ridge: np.ndarray, allowed: np.ndarray) -> list[int]:
    chosen: list[int] = []
    M = space.base + ridge
    previous: np.ndarray | None = None  # D gains at the last M (bounds at the next: lazy greedy)
    for _ in track(range(k), f"design: greedy choice ({name})", unit="configuration"):
        pool = np.flatnonzero(allowed)
        full = np.linalg.matrix_rank(M - ridge) >= space.p if chosen or space.kept else False
        if name == "D" and previous is not None:
            i = _lazy_d(M, pool, space, previous)
        elif name == "D":  # the first step: every exact gain, as _best takes them
            inv = inverse(M)
            assert inv is not None
            vals = gains("D", M, space.jacobians[pool], space)
            previous = np.full(len(space.candidates), np.inf)  # (no bound for a candidate not in the pool)
            previous[pool] = vals - inv[1]
            i = int(pool[int(np.argmax(vals))])
        else:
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
    downdates = _Downdates(space) if name == "D" else None
    for npass in range(max_passes):
        swapped = False
        for slot in track(range(len(chosen)), f"design: exchange pass {npass + 1} ({name})", unit="slot"):
            j = chosen[slot]
            without = M - space.jacobians[j].T @ space.jacobians[j]
            pool = np.flatnonzero(allowed)
            if not pool.size:
                return chosen, history
            if downdates is not None:
                i = downdates.best(M, without, j, pool)
            else:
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
    p = space.p
    A = packed_information(space)  # M(w) = sum_i w_i J_i^T J_i and d_i = <J_i^T J_i, M^-1>: one pass each
    w = np.full(A.shape[0], 1.0 / A.shape[0])
    bound = float("inf")
    # the bar's total is the cap: the algorithm usually converges earlier and the bar just ends
    for _ in track(range(iterations), "design: relaxation (D-optimal weights)", unit="iteration"):
        inv = inverse(_unpack(w @ A, p))
        if inv is None:
            raise UsageError("the candidates do not identify the parameters")
        Minv, logdet = inv
        d = A @ _pack(Minv)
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
