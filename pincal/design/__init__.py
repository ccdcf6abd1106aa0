"""Experiment design: which configurations to measure, chosen on the identification Jacobian.

Each candidate configuration ``q_i`` gives ``r`` rows of the identification Jacobian ``J_i``
(``r x p``) on the ``p`` identifiable parameters, nuisance parameters of the measurement kind
(base, tool, ...) included, with the columns scaled as in the identifiability analysis (metres,
and radians times ``L``). With independent noise ``sigma`` per row, the configurations ``S``
(and the ones already measured, information ``M_0``) give::

    M(S) = M_0 + sum_{i in S} J_i^T J_i,        Cov(dz) ~= sigma^2 M(S)^-1

Criteria, all maximised (``B = mean_w J_w^T J_w`` over workspace configurations ``w``, the
metric of the workspace prior, :mod:`pincal.calibration.workspace_prior`):

* ``D``: ``log det M`` (the volume of the confidence ellipsoid; the default);
* ``A``: ``-tr M^-1`` (the mean parameter variance / sigma^2);
* ``E``: ``lambda_min(M)`` (the worst-determined direction);
* ``I``: ``-tr(B M^-1)``: the mean prediction variance of the measured frame over the
  workspace / sigma^2 (I- or V-optimality): accuracy where the robot will work;
* ``G``: ``-max_w tr(J_w M^-1 J_w^T)``: the worst prediction variance over (up to
  :data:`G_SAMPLES` of) the workspace configurations.

Adding candidate ``i`` (Woodbury, ``C_i = I_r + J_i M^-1 J_i^T``, ``Y_i = J_i M^-1``)::

    log det(M + J_i^T J_i) = log det M + log det C_i
    (M + J_i^T J_i)^-1     = M^-1 - Y_i^T C_i^-1 Y_i

so ``tr M^-1`` drops by ``tr(C_i^-1 Y_i Y_i^T)`` and ``tr(B M^-1)`` by ``tr(C_i^-1 Y_i B Y_i^T)``.

Search (:func:`select`):

1. greedy forward selection, D-optimal until ``M`` has full rank, then on the criterion;
2. exchange (modified Fedorov, Cook and Nachtsheim 1980): for each chosen configuration in
   turn, the candidate that most improves the criterion when it replaces it; a swap is kept
   only if it improves the criterion, so the criterion never decreases; passes repeat until
   one changes nothing. ``E`` and ``G`` are evaluated exactly only on the :data:`SCREEN`
   candidates with the best D (resp. I) gain. For ``D`` the greedy steps and the exchange's
   take the exact gains only of the candidates that a bound cannot rule out (the last step's
   gains in the greedy, a Woodbury downdate in the exchange: ``pincal.design.search``): the
   same choices as the exact gains of every candidate.
3. for ``D`` without kept configurations, the convex relaxation (approximate design weights
   ``w``, ``sum w = 1``) by the multiplicative algorithm (Titterington 1976; Silvey,
   Titterington and Torsney 1978): ``w_i <- w_i d_i / p``, ``d_i = tr(J_i M(w)^-1 J_i^T)``
   (``M(w)`` and every ``d_i`` from the candidates' packed ``J_i^T J_i``: one pass each).
   By the Kiefer-Wolfowitz equivalence theorem ``max_i d_i >= p``, with equality at the optimum,
   and ``log det M* <= log det M(w) + p log(max_i d_i / p)`` (Atwood 1969). ``K`` configurations
   have ``log det M(S) <= p log K + log det M*``: a lower bound on the D-efficiency of the
   chosen set. Its ``K`` largest weights are a second start for the exchange (the better end
   is kept).

During the search ``M`` carries a ridge ``eps I`` (``eps = 1e-9`` of the mean diagonal of one
configuration's information) so that incomplete sets compare; reported values use ``M``.
The Jacobian is taken at the nominal parameters (standard for calibration design: the
nominal base frame and tool registration change it little).

The chosen configurations are then ordered to shorten the path (:func:`order_path`).
"""

from pincal.design.candidates import Validity, draw_candidates, exclude_kept, tracker_visibility, valid_candidates
from pincal.design.criteria import (
    CRITERIA,
    DEFAULT_NOISE,
    G_SAMPLES,
    DesignSpace,
    Quality,
    design_space,
    gains,
    objective,
    quality,
    search_ridge,
)
from pincal.design.kinds import kind_jacobian, measurement_kind, position_only
from pincal.design.path import order_path, path_length
from pincal.design.plan import Design, DesignProblem, design_model, design_problem, plan
from pincal.design.search import SCREEN, Selection, check_size, random_sets, relaxation, select

__all__ = [
    "CRITERIA",
    "DEFAULT_NOISE",
    "G_SAMPLES",
    "SCREEN",
    "Design",
    "DesignProblem",
    "DesignSpace",
    "Quality",
    "Selection",
    "Validity",
    "check_size",
    "design_model",
    "design_problem",
    "design_space",
    "draw_candidates",
    "exclude_kept",
    "gains",
    "kind_jacobian",
    "measurement_kind",
    "position_only",
    "objective",
    "order_path",
    "path_length",
    "plan",
    "quality",
    "random_sets",
    "relaxation",
    "search_ridge",
    "select",
    "tracker_visibility",
    "valid_candidates",
]
