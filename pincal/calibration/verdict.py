"""Did it work, where, and what next: the verdict of a calibration in a few numbers.

The headline is measured on the verification poses when there are any (poses the calibration did
not fit: the honest yardstick), else on the identification poses, which a fitted model always
improves (the headline then says so). A pose is *flagged* when its calibrated error is more than
:data:`FLAG_FACTOR` times its set's RMS: for Gaussian measurement noise a position error norm
beyond 2.5 RMS has a probability of 3e-4 (``chi2(3) > 3 * 2.5**2``), so a flagged pose is a
mis-measurement, a bad joint reading or a region the model cannot fit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pincal.kinds.errors import ErrorStats

if TYPE_CHECKING:
    from pincal.calibration.excitation import Excitation
    from pincal.calibration.outliers import Outliers

#: A pose whose calibrated error exceeds this many times its set's RMS is flagged.
FLAG_FACTOR = 2.5


@dataclass(frozen=True)
class Flagged:
    """A pose whose calibrated error stands out.

    Attributes:
        set: ``identification`` or ``verification``.
        index: Row of the pose in its set (0-based).
        label: The pose's label.
        translation: Calibrated position error [m].
        rotation: Calibrated rotation error [rad], or None.
        why: ``position``, ``rotation`` or both, with the factor.
    """

    set: str
    index: int
    label: str
    translation: float
    rotation: float | None
    why: str


@dataclass(frozen=True)
class Verdict:
    """The answer to "did it work": numbers, flagged poses, what next.

    Attributes:
        set: The set the headline is measured on (``verification``, else ``identification``).
        poses: Its number of poses.
        before: RMS position error before [m].
        after: RMS position error after [m].
        rotation_before: RMS rotation error before [rad], or None.
        rotation_after: RMS rotation error after [rad], or None.
        helped: Whether the calibration helped (no concern: converged, not worse on verification).
        flagged: The poses whose calibrated error stands out (both sets).
        concerns: Why it may not have helped (:meth:`CalibrationResult.concerns`).
        next_steps: What to do next, for people.
        outliers: Labels of the observations the outlier check found (worst first).
        robust: The loss they were down-weighted with (``cauchy``), or None (kept in the fit).
        undetermined: Whether the identification data cannot determine the result (excitation).
    """

    set: str
    poses: int
    before: float
    after: float
    rotation_before: float | None
    rotation_after: float | None
    helped: bool
    flagged: tuple[Flagged, ...]
    concerns: tuple[str, ...]
    next_steps: tuple[str, ...]
    outliers: tuple[str, ...] = ()
    robust: str | None = None
    undetermined: bool = False

    @property
    def gain(self) -> float:
        """Relative improvement of the RMS position error [-] (negative: worse)."""
        return 1.0 - self.after / self.before if self.before > 0 else 0.0

    @property
    def headline(self) -> str:
        """``verification 4.875 -> 3.076 mm, 37 % better (rotation ...); 2 poses flagged``."""
        word = "better" if self.gain >= 0 else "worse"
        text = (
            f"{self.set} ({self.poses} poses) {self.before * 1e3:.3f} -> {self.after * 1e3:.3f} mm, "
            f"{abs(self.gain) * 100:.0f} % {word}"
        )
        if self.rotation_before is not None and self.rotation_after is not None and self.rotation_before > 0:
            g = 1.0 - self.rotation_after / self.rotation_before
            text += (
                f" (rotation {self.rotation_before * 1e3:.2f} -> {self.rotation_after * 1e3:.2f} mrad, "
                f"{abs(g) * 100:.0f} % {'better' if g >= 0 else 'worse'})"
            )
        n = len(self.flagged)
        text += f"; {n} pose{'' if n == 1 else 's'} flagged" if n else "; no pose flagged"
        if self.outliers:
            k = len(self.outliers)
            done = f"down-weighted ({self.robust} loss)" if self.robust else "kept in the fit"
            text += f", {k} outlier{'' if k == 1 else 's'} {done}"
        if self.set == "identification":
            text += " (fitted poses only: give --verify poses for an honest figure)"
        if self.undetermined:
            return "CALIBRATION UNDETERMINED: " + text
        return ("CALIBRATION DID NOT HELP: " if not self.helped else "") + text

    def summary(self) -> str:
        """The headline and the next steps, one per line."""
        return "\n".join([self.headline, *(f"  next: {s}" for s in self.next_steps)])

    def __repr__(self) -> str:
        return f"Verdict({self.headline!r})"

    def _repr_html_(self) -> str:
        import html

        colour = "#1e7d32" if self.helped else "#b71c1c"
        steps = "".join(f"<li>{html.escape(s)}</li>" for s in self.next_steps)
        return f'<p style="color:{colour};font-weight:600">{html.escape(self.headline)}</p><ul>{steps}</ul>'


def flagged_poses(
    name: str, stats: ErrorStats, labels: Sequence[str] = (), factor: float = FLAG_FACTOR
) -> list[Flagged]:
    """The poses of one set whose calibrated error exceeds ``factor`` times the set's RMS (worst first)."""
    out = []
    t, r = stats.translation, stats.rotation
    rms_t, rms_r = stats.rms_translation, stats.rms_rotation
    for i in range(stats.poses):
        why = []
        if rms_t > 0 and t[i] > factor * rms_t:
            why.append(f"position {t[i] / rms_t:.1f}x the RMS")
        if r is not None and rms_r and r[i] > factor * rms_r:
            why.append(f"rotation {r[i] / rms_r:.1f}x the RMS")
        if why:
            label = labels[i] if i < len(labels) else str(i + 1)
            out.append(Flagged(name, i, label, float(t[i]), None if r is None else float(r[i]), ", ".join(why)))
    return sorted(out, key=lambda f: -f.translation / rms_t if rms_t > 0 else 0.0)


def verdict_of(
    identification: tuple[ErrorStats, ErrorStats],
    verification: tuple[ErrorStats, ErrorStats] | None,
    concerns: Sequence[str] = (),
    labels: Mapping[str, Sequence[str]] | None = None,
    outliers: Outliers | None = None,
    excitation: Excitation | None = None,
    compliances: Sequence[str] = (),
) -> Verdict:
    """The verdict of a calibration's errors (see the module docstring).

    Args:
        identification: Errors ``(before, after)`` on the identification poses.
        verification: The same on the verification poses, or None.
        concerns: Why it may not have helped.
        labels: Set name -> pose labels (for the flagged poses).
        outliers: What the outlier check found, or None.
        excitation: What the identification data excite, or None.
        compliances: The joints with a non-zero compliance (a URDF cannot hold them).
    """
    labels = labels or {}
    name, (before, after) = (
        ("verification", verification) if verification is not None else ("identification", identification)
    )
    flagged = flagged_poses("identification", identification[1], labels.get("identification", ()))
    if verification is not None:
        flagged += flagged_poses("verification", verification[1], labels.get("verification", ()))
    found = outliers.found if outliers is not None else ()
    undetermined = excitation is not None and excitation.undetermined
    outlying = {(o.block, o.index) for o in found}
    steps = []
    if undetermined:
        steps.append(
            "measure configurations spread over the workspace (pincal design chooses them) and calibrate again"
        )
    if concerns:
        steps.append("do not use this model: try another preset (--preset auto), more poses or other data")
    if verification is None:
        steps.append("measure a few poses the calibration does not see and score them with --verify")
    if found:
        shown = ", ".join(o.label for o in found[:4]) + (" ..." if len(found) > 4 else "")
        done = f"the {outliers.robust} loss down-weighted them" if outliers and outliers.robust else "kept in the fit"
        steps.append(f"check the outliers ({shown}; {done}): re-measure them, or drop them if they were mis-measured")
    # identification poses that are outliers are named once, with the outliers
    others = [f for f in flagged if not (f.set == "identification" and ("poses", f.index) in outlying)]
    if others:
        shown = ", ".join(f"{f.set} {f.label}" for f in others[:4]) + (" ..." if len(others) > 4 else "")
        steps.append(f"check the flagged poses ({shown}): re-measure them, or drop them if they were mis-measured")
    if not concerns and compliances:
        steps.append(
            f"use it: the result JSON holds {len(compliances)} joint compliances ({', '.join(compliances[:4])}"
            + (" ..." if len(compliances) > 4 else "")
            + "), which a URDF cannot: pincal compensate RESULT.json corrects the commands for them; for a URDF "
            "alone calibrate with --urdf OUT.urdf (--preset auto then leaves compliance out) or --preset "
            "placements --regularize workspace; see where the errors were: pincal view RESULT.json"
        )
    elif not concerns:
        steps.append("use it: --urdf OUT.urdf or --delta OUT.yaml; see where the errors were: pincal view RESULT.json")
    return Verdict(
        set=name,
        poses=after.poses,
        before=before.rms_translation,
        after=after.rms_translation,
        rotation_before=before.rms_rotation,
        rotation_after=after.rms_rotation,
        helped=not concerns,
        flagged=tuple(flagged),
        concerns=tuple(concerns),
        next_steps=tuple(steps),
        outliers=tuple(o.label for o in found),
        robust=outliers.robust if outliers is not None and found else None,
        undetermined=undetermined,
    )


def worst(stats: ErrorStats, n: int = 10) -> np.ndarray:
    """Indices of the ``n`` poses with the largest calibrated position error, worst first."""
    return np.argsort(-stats.translation, kind="stable")[:n]
