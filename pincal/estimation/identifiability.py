"""Identifiability of the free parameters, on the data's own Jacobian, before solving.

Columns are scaled so that metres and radians compare: a radian parameter is measured in
``L * rad`` (the characteristic length of the residual weighting), i.e. its column is divided
by ``L``. On that scaled Jacobian ``J~`` (rows = residuals, columns = free parameters):

* singular values ``s_1 >= ... >= s_n``, numerical rank ``r = #{s_i > rtol * s_1}``;
* condition number ``s_1 / s_r`` of the identifiable subset;
* observability indices (Borm and Menq 1991; Nahvi and Hollerbach 1996), on the identifiable
  subset, with ``m`` poses: ``O1 = (s_1 ... s_r)^(1/r) / sqrt(m)``, ``O3 = s_r`` (minimum
  singular value), ``O4 = s_r^2 / s_1`` (noise amplification index);
* for a rank-deficient set, a deterministic minimal set of parameters to fix: QR with column
  pivoting (:func:`pivoted_columns`, stable tie-break) on ``J~`` with each bounded column
  further weighted by its bound half-width (in the same scaled units), so that wide-bound
  parameters are kept and can absorb the fixed ones within their bounds; ties go to the
  earlier parameter.
* for every fixed parameter, its *dependent group*: the kept parameters whose columns combine
  into its column (the direction the data cannot see); a column below ``rtol * s_1`` is a
  parameter the data do not see at all, a group of one (:func:`describe_group` names groups
  by what their members describe: base frame, tool, joint, plane, camera).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pincal.geometry.linalg import Normal, triangular_factor
from pincal.io.display import html_repr, short_repr
from pincal.model.parameters import ParameterSet

#: Relative singular-value threshold of the numerical rank.
DEFAULT_RTOL = 1e-9


@dataclass(frozen=True)
class Identifiability:
    """Result of the identifiability analysis.

    Attributes:
        names: Free parameter names analysed (in parameter-set order).
        singular_values: Of the scaled Jacobian of all free parameters, descending.
        rank: Numerical rank.
        identifiable: Names of the parameters kept free.
        fixed: Names of the parameters fixed to remove the rank deficiency.
        groups: For each fixed parameter, ``[fixed, partner, ...]``.
        condition_number: ``s_1 / s_r`` on the identifiable subset.
        O1, O3, O4: Observability indices on the identifiable subset.
        rtol: Rank threshold used.
    """

    __repr__ = short_repr
    _repr_html_ = html_repr

    names: tuple[str, ...]
    singular_values: np.ndarray
    rank: int
    identifiable: tuple[str, ...]
    fixed: tuple[str, ...]
    groups: tuple[tuple[str, ...], ...]
    condition_number: float
    O1: float
    O3: float
    O4: float
    rtol: float = DEFAULT_RTOL
    subset_singular_values: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def deficient(self) -> bool:
        """True when some free parameters cannot be identified."""
        return bool(self.fixed)

    def summary(self) -> str:
        """Human-readable summary (a few lines)."""
        lines = [
            f"free parameters {len(self.names)}, rank {self.rank}, condition number "
            f"{self.condition_number:.3g}, O1 {self.O1:.3g}, O3 {self.O3:.3g}, O4 {self.O4:.3g}"
        ]
        for g in self.groups:
            lines.append(f"  fixed {g[0]} (dependent group: {', '.join(g)})")
        return "\n".join(lines)


def describe_group(group: tuple[str, ...], parameters: ParameterSet) -> str:
    """A dependent group in the terms of what its parameters describe.

    ``X, Y (base frame) trade off with plane.p1.d (plane p1)``: members are named with their
    owner (the base frame, the tool, a joint, a plane, a camera, ...); a group of one is a
    parameter the data do not see at all (its column is zero).
    """
    parts: dict[str, list[str]] = {}
    for name in group:
        p = parameters[name]
        parts.setdefault(_owner(p.owner, p.kind.value), []).append(name)
    if len(group) == 1:
        return f"the data do not see {group[0]} ({next(iter(parts))}) at all"
    text = [f"{', '.join(names)} ({owner})" for owner, names in parts.items()]
    if len(text) == 1:
        return f"{text[0]} trade off among themselves"
    return f"{text[0]} trade off with {'; '.join(text[1:])}"


def _owner(owner: str, kind: str) -> str:
    if kind == "base":
        return "base frame"
    if kind == "tool":
        return f"tool in {owner}" if owner else "tool"
    if kind == "nuisance":
        return owner or "measured object"
    return f"joint {owner}" if owner else kind


#: Gravity torque [N m] (force [N]) a compliance's column is scaled by, as if its deflection
#: were an angle (length) parameter: a typical joint's load on a small arm.
REFERENCE_TORQUE = 10.0


def scale_columns(parameters: ParameterSet, names: tuple[str, ...], length: float) -> np.ndarray:
    """Column scale making metres and radians compare: 1 for m, ``1/L`` for rad.

    A compliance (rad/Nm, m/N) is scaled as the angle (length) it deflects by under
    :data:`REFERENCE_TORQUE`.
    """
    index = [parameters.index(n) for n in names]
    metres = parameters.metres[index]
    scale = np.where(metres, 1.0, 1.0 / length)
    for k, i in enumerate(index):
        p = parameters.parameters[i]
        if p.kind.value == "compliance":
            scale[k] = (1.0 if p.motion.is_translation else 1.0 / length) / REFERENCE_TORQUE
    return scale


def pivoted_columns(A: np.ndarray, rank: int, tie: float = 1e-2) -> np.ndarray:
    """Column order of a QR with column pivoting, with a stable tie-break.

    Greedy Gram-Schmidt (with re-orthogonalisation): at each step the column with the largest
    norm orthogonal to those already chosen wins; columns within ``tie`` (relative) of that
    norm count as tied and the earliest one is taken, so that tiny differences between data
    sets do not flip the choice among equally good parameters.
    """
    n = A.shape[1]
    Rm = np.array(A, dtype=float)
    order: list[int] = []
    left = list(range(n))
    for _ in range(min(rank, n)):
        # column norms as np.linalg.norm(axis=0) computes them, on every column at once
        norms = np.sqrt(np.add.reduce(Rm * Rm, axis=0))[left]
        best = norms.max()
        k = left[int(np.flatnonzero(norms >= (1.0 - tie) * best)[0])]
        q = Rm[:, k] / np.linalg.norm(Rm[:, k])
        for _ in range(2):
            Rm -= q[:, None] * (q @ Rm)  # np.outer's arithmetic without its conversions
        order.append(k)
        left.remove(k)
    return np.array(order + left, dtype=int)


def analysis_scale(parameters: ParameterSet, names: tuple[str, ...], length: float) -> np.ndarray:
    """The column scale of :func:`analyse`: 1 for metres, ``1/L`` for radians (compliances as radians)."""
    at = [parameters.index(name) for name in names]
    return np.where(parameters.metres[at], 1.0, 1.0 / length)


def analyse(
    J: np.ndarray | Normal,
    parameters: ParameterSet,
    length: float,
    n_poses: int,
    rtol: float = DEFAULT_RTOL,
    names: tuple[str, ...] | None = None,
) -> Identifiability:
    """Identifiability of the free parameters from the Jacobian of their columns.

    Args:
        J: Jacobian of the residuals with respect to the free parameters, shape ``(rows, n)``, or
            its streamed reductions (:class:`~pincal.geometry.linalg.Normal`, with the factor of
            :func:`analysis_scale`).
        parameters: The parameter set (for units and bounds).
        length: Characteristic length ``L`` [m/rad].
        n_poses: Number of poses (for O1).
        rtol: Relative rank threshold.
        names: Names of the columns of ``J``; default the free parameters.
    """
    names = tuple(names if names is not None else parameters.free_names)
    n = len(names)
    at = [parameters.index(name) for name in names]
    scale = analysis_scale(parameters, names, length)
    if J.shape[0] > n:
        # Column norms, orthogonality and singular values are those of the triangular factor
        # of Js = J diag(scale) = Q Rf (Q orthonormal): work on the n x n factor, not on 6 m
        # rows, and build it chunk by chunk (no scaled copy of J).
        Js = triangular_factor(J, scale)
    else:
        Js = J * scale[None, :]
    s = np.linalg.svd(Js, compute_uv=False) if n else np.zeros(0)
    smax = s[0] if s.size else 0.0
    rank = int(np.count_nonzero(s > rtol * smax)) if smax > 0 else 0

    # Bound-aware pivoting: weight each column by its bound half-width in scaled units.
    lower, upper = parameters.lower[at], parameters.upper[at]
    bounded = np.isfinite(lower) & np.isfinite(upper)
    with np.errstate(invalid="ignore"):  # (inf - inf of an unbounded one is replaced below)
        width = np.where(bounded, 0.5 * (upper - lower) / scale, np.nan)
    # Unbounded parameters can absorb anything: weigh them above every bounded one.
    width[~bounded] = 10.0 * width[bounded].max() if bounded.any() else 1.0
    width = width / width.max() if n else width
    piv = pivoted_columns(Js * width[None, :], rank)
    keep = np.sort(piv[:rank])
    drop = np.sort(piv[rank:])
    identifiable = tuple(names[k] for k in keep)
    fixed = tuple(names[k] for k in drop)

    groups = []
    if drop.size:
        Jk = Js[:, keep]
        coefs, *_ = np.linalg.lstsq(Jk, Js[:, drop], rcond=None)  # one solve, all dropped columns
        col_norms = np.linalg.norm(Jk, axis=0)
        for j, k in enumerate(drop):
            contrib = np.abs(coefs[:, j]) * col_norms
            norm = float(np.linalg.norm(Js[:, k]))
            if norm <= rtol * smax:  # a column the data do not see at all: no partners, only round-off
                groups.append((names[k],))
                continue
            partners = [names[keep[i]] for i in np.flatnonzero(contrib > 1e-6 * norm)]
            groups.append((names[k], *partners))

    sk = np.linalg.svd(Js[:, keep], compute_uv=False) if keep.size else np.zeros(0)
    if sk.size and sk[-1] > 0:
        cond = float(sk[0] / sk[-1])
        O1 = float(np.exp(np.add.reduce(np.log(sk)) / sk.size) / np.sqrt(max(n_poses, 1)))  # (np.mean's arithmetic)
        O3 = float(sk[-1])
        O4 = float(sk[-1] ** 2 / sk[0])
    else:
        cond, O1, O3, O4 = float("inf"), 0.0, 0.0, 0.0
    s.setflags(write=False)
    sk.setflags(write=False)
    return Identifiability(names, s, rank, identifiable, fixed, tuple(groups), cond, O1, O3, O4, rtol, sk)
