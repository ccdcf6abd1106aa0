"""The report's answers to "did it work, where, and what next": verdict, steps, worst poses, ISO 9283, glossary.

:func:`spatial_sets` pairs each pose set of a calibration with its errors (the identification
and verification sets in the order the errors were computed), so that the report can show where
the errors were: the worst poses, the errors against each joint's value, a map of the workspace
(:mod:`pincal.outputs.plots_spatial`) and, where the data repeat a pose, ISO 9283's pose accuracy
and repeatability (:mod:`pincal.calibration.iso9283`). Markdown sections come out as lists of
lines, like the rest of :mod:`pincal.outputs.report`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pincal.calibration.excitation import UNDETERMINED_RATIO
from pincal.calibration.iso9283 import pose_accuracy
from pincal.calibration.results import CalibrationResult
from pincal.calibration.verdict import FLAG_FACTOR, Verdict
from pincal.kinds.errors import ErrorStats
from pincal.model.parameters import BASE_NAMES, Kind

if TYPE_CHECKING:
    from pincal.calibration.outliers import Outliers
    from pincal.calibration.pipeline import Calibration

#: Rows of the worst-poses table.
WORST = 10


@dataclass(frozen=True, eq=False)
class SpatialSet:
    """A pose set beside its errors: where each error was.

    Attributes:
        name: ``identification`` or ``verification``.
        labels: Pose labels.
        q: Joint readings ``(m, n)`` [rad or m].
        joint_names: The joints of ``q``'s columns.
        prismatic: Per joint, whether it is prismatic (shown in mm, else in degrees).
        position: Measured positions ``(m, 3)`` [m] in the measurement frame.
        errors: ``(before, after)`` of the set.
    """

    name: str
    labels: tuple[str, ...]
    q: np.ndarray
    joint_names: tuple[str, ...]
    prismatic: tuple[bool, ...]
    position: np.ndarray
    errors: tuple[ErrorStats, ErrorStats]

    def joint_values(self) -> np.ndarray:
        """Joint readings for people: degrees, or mm for prismatic joints."""
        return self.q * np.where(self.prismatic, 1e3, 180.0 / math.pi)


def spatial_sets(calibration: Calibration) -> list[SpatialSet]:
    """The calibration's identification and verification pose sets with their errors (empty for other kinds)."""
    result = calibration.result
    robot = calibration.model.robot
    out = []
    for name, poses, pair in (
        ("identification", calibration.poses, result.identification),
        ("verification", calibration.verify, result.verification),
    ):
        if poses is None or pair is None or pair[1].poses != len(poses) or pair[1].what == "observations":
            continue
        prismatic = tuple(
            robot.model.joints[robot.model.getJointId(j)].shortname().startswith("JointModelP")
            for j in poses.joint_names
        )
        out.append(
            SpatialSet(
                name, tuple(poses.labels), np.asarray(poses.q), tuple(poses.joint_names), prismatic,
                np.asarray(poses.position), pair,
            )
        )  # fmt: skip
    return out


def verdict_section(
    verdict: Verdict, viewer: str | None, view_command: str | None, result: CalibrationResult | None = None
) -> list[str]:
    """The headline, what the data could answer (excitation, outliers), the next steps and where to look in 3-D."""
    lines = ["", "## Verdict", "", f"**{verdict.headline}**", ""]
    lines += [f"- concern: {c}" for c in verdict.concerns]
    lines += [f"- data: {d}" for d in data_notes(result)] if result is not None else []
    lines += [f"- next: {s}" for s in verdict.next_steps]
    if viewer:
        lines += ["", f"[Open the 3-D view of the errors]({viewer}) (the page beside this report, offline)."]
    elif view_command:
        lines += ["", f"3-D view of the errors, pose by pose: `{view_command}`."]
    return lines


def data_notes(result: CalibrationResult) -> list[str]:
    """What the identification data could answer: their excitation and the outliers found (one line each)."""
    out = []
    ex = result.excitation
    if ex is not None:
        out += [f"joint {j} never moves in the identification data (span {s:.2g})" for j, s in ex.still]
        if np.isfinite(ex.ratio):
            what = "the data cannot determine the result" if ex.undetermined else "well enough excited"
            out.append(
                f"excitation ratio {ex.ratio:.3g} ({what}; well-spread data: 2-30, undetermined above "
                f"{UNDETERMINED_RATIO:,.0f}): the weakest direction is mostly {', '.join(ex.weakest[:4])}"
                + ("; a nominal-tolerance prior held it" if ex.tolerance is not None else "")
            )
    o = result.outliers
    if o is not None:
        note = o.note()
        out.append(note if note is not None else f"no outlier among the {o.observations} observations")
    return out


def steps_section(result: CalibrationResult, calibration: Calibration | None, choice_label: str | None) -> list[str]:
    """What was done, in order; the registered base and tool as their own step."""
    robot = result.model.robot
    n = result.identification[1].poses
    what = result.identification[1].what
    lines = ["", "## What was done", ""]
    lines.append(f"1. Robot `{robot.name}`, measured frame `{robot.frame}`; {n} identification {what}.")
    registered = dict(calibration.setup.nominal) if calibration is not None else {}
    base_mode = calibration.setup.base if calibration is not None else ""
    if registered and base_mode == "auto":
        cells = []
        for name in [*BASE_NAMES, *(p.name for p in result.parameters if p.kind == Kind.TOOL)]:
            if name in registered:
                k, unit = (1e3, "mm") if result.parameters[name].unit == "m" else (1e3, "mrad")
                cells.append(f"{name} {registered[name] * k:.3f} {unit}")
        lines.append(
            "2. **Base and tool registered onto the identification data** (a rigid fit with the URDF's "
            "kinematics, before any calibration): where the tracker stands and where its target sits on the "
            f"robot are unknown until measured. Registered: {', '.join(cells)}. The *nominal* (before) errors "
            "below are those of this registered URDF model."
        )
    elif base_mode == "paper":
        lines.append(
            "2. Base frame from the paper's known poses (eq. 12), not registered onto the identification data."
        )
    else:
        lines.append("2. Base and tool frames as given (not registered onto the data).")
    model = choice_label or f"preset `{result.parameters.name}`"
    ident = result.identifiability
    lines.append(
        f"3. Model: {model}; {len(ident.names)} free parameters, {len(ident.identifiable)} identifiable from these "
        f"data, solved by {result.solver.method} in {result.solver.iterations} iterations "
        f"({'converged' if result.solver.converged else 'NOT converged'})."
    )
    if result.verification is not None:
        lines.append(f"4. Scored on {result.verification[1].poses} verification poses the calibration did not see.")
    else:
        lines.append("4. No verification poses: the figures below are on the fitted poses (optimistic).")
    return lines


def outside_range(sets: list[SpatialSet], s: SpatialSet, i: int) -> list[str]:
    """The joints of pose ``i`` of ``s`` outside the range the identification poses cover (a verification pose)."""
    ident = next((t for t in sets if t.name == "identification"), None)
    if ident is None or s is ident:
        return []
    shown, ref = s.joint_values(), ident.joint_values()
    out = []
    for c, joint in enumerate(s.joint_names):
        if joint not in ident.joint_names:
            continue
        col = ref[:, ident.joint_names.index(joint)]
        lo, hi = float(col.min()), float(col.max())
        margin = 0.05 * max(hi - lo, 1e-9)
        x = float(shown[i, c])
        if x < lo - margin or x > hi + margin:
            unit = "mm" if s.prismatic[c] else "deg"
            out.append(f"{joint} {x:.0f} {unit} (identification {lo:.0f}..{hi:.0f})")
    return out


def worst_section(sets: list[SpatialSet], images: dict[str, str], outliers: Outliers | None = None) -> list[str]:
    """The poses with the largest calibrated error, both sets together, and where they are.

    An identification pose the outlier check found is marked ``outlier`` with its size in robust
    standard deviations (``sigma``).
    """
    # the identification pose set's block is named "poses" (pincal.kinds.pose_block)
    outlying = {o.index: o.ratio for o in (outliers.found if outliers is not None else ()) if o.block == "poses"}
    rows = []
    for s in sets:
        before, after = s.errors
        for i in range(after.poses):
            rows.append((float(after.translation[i]), s, i))
    rows.sort(key=lambda r: -r[0])
    rot = any(s.errors[1].rotation is not None for s in sets)
    lines = [
        "",
        "## Worst poses",
        "",
        f"The {min(WORST, len(rows))} poses with the largest position error after calibration; *flagged*: more "
        f"than {FLAG_FACTOR:g} times its set's RMS (rare for measurement noise alone: re-measure or drop them); "
        "*outlier*: an identification pose the noise cannot explain, down-weighted by --loss auto; "
        "*outside*: joints beyond the range the identification poses cover (the model extrapolates there: measure "
        "identification poses there too).",
        "",
        "| set | pose | after (mm) | before (mm) |"
        + (" after (mrad) | before (mrad) |" if rot else "")
        + " flagged | outside the identification range |",
        "|---|---|---:|---:|" + ("---:|---:|" if rot else "") + "---|---|",
    ]
    for t, s, i in rows[:WORST]:
        before, after = s.errors
        flag = []
        if after.rms_translation > 0 and t > FLAG_FACTOR * after.rms_translation:
            flag.append("position")
        if s.name == "identification" and i in outlying:
            flag.append(f"outlier ({outlying[i]:.0f} sigma)")
        cells = [s.name, s.labels[i], f"{t * 1e3:.3f}", f"{before.translation[i] * 1e3:.3f}"]
        if rot:
            if after.rotation is not None and before.rotation is not None:
                r = after.rotation[i]
                if after.rms_rotation and r > FLAG_FACTOR * after.rms_rotation:
                    flag.append("rotation")
                cells += [f"{r * 1e3:.2f}", f"{before.rotation[i] * 1e3:.2f}"]
            else:
                cells += ["-", "-"]
        lines.append("| " + " | ".join([*cells, ", ".join(flag), "; ".join(outside_range(sets, s, i))]) + " |")
    for key, text in (
        ("map", "Where the errors are: measured positions in the measurement frame, coloured by the error"),
        ("joints", "Errors against each joint's value (a trend says the model misses something in that joint)"),
    ):
        if key in images:
            lines += ["", text + ".", "", f"![{text}]({images[key]})"]
    return lines


def iso_section(sets: list[SpatialSet]) -> list[str]:
    """ISO 9283 AP and RP of the poses the data repeat, or how to get them."""
    found = [(s, r) for s in sets for r in pose_accuracy(s.q, s.position, s.errors)]
    lines = ["", "## Pose accuracy and repeatability (ISO 9283)", ""]
    if not found:
        return lines + [
            "No pose is repeated in these data (joint readings equal within 1 mrad or 1 mm), so ISO 9283's pose "
            "accuracy AP and repeatability RP cannot be given: send the robot to one pose several times (the "
            "standard asks for 30) and measure it each time."
        ]
    rot = any(r.ap_rotation_after is not None for _, r in found)
    lines += [
        "AP: distance from the model's predicted position to the barycentre of the measured ones (before: nominal "
        "model, after: calibrated); RP = mean + 3 std of the distances to that barycentre (the robot's and the "
        "tracker's repeatability: no calibration changes it).",
        "",
        "| set | pose (first row) | visits | AP before (mm) | AP after (mm) | RP (mm) |"
        + (" AP rotation before (mrad) | after (mrad) |" if rot else ""),
        "|---|---|---:|---:|---:|---:|" + ("---:|---:|" if rot else ""),
    ]
    for s, r in found[:20]:
        cells = [s.name, s.labels[r.rows[0]], str(len(r.rows))]
        cells += [f"{r.ap_before * 1e3:.3f}", f"{r.ap_after * 1e3:.3f}", f"{r.rp * 1e3:.3f}"]
        if rot:
            b, a = r.ap_rotation_before, r.ap_rotation_after
            cells += ["-" if b is None else f"{b * 1e3:.2f}", "-" if a is None else f"{a * 1e3:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


GLOSSARY = (
    (
        "RMS",
        "root mean square over the poses of the position error |p_measured - p_predicted| (or the rotation "
        "angle between the measured and predicted frames)",
    ),
    ("nominal / before", "the robot's description (URDF) with the base and tool registered onto the data"),
    (
        "identification / verification poses",
        "the poses the calibration fits / poses it never sees, which say how it will do elsewhere",
    ),
    (
        "not identifiable",
        "a parameter these poses cannot tell apart from others (its *dependent group*): it is held "
        "at its nominal value and its partners absorb its effect; expected for redundant models",
    ),
    ("dependent group", "parameters that move the measured frame the same way for every pose of the data"),
    ("released", "a not-identifiable parameter freed again because holding it pushed a partner onto its bound"),
    ("at a bound", "an estimate stopped by its allowed range: the model or the range may be wrong"),
    (
        "condition number",
        "ratio of the largest to the smallest singular value of the scaled Jacobian: how unevenly "
        "the poses excite the parameters (large: some barely seen)",
    ),
    (
        "O1, O3, O4",
        "observability indices (Borm and Menq 1991; Nahvi and Hollerbach 1996) from those singular "
        "values: O1 their geometric mean over the square root of the poses (overall excitation), O3 the smallest (the "
        "weakest direction), O4 the smallest squared over the largest (noise amplification); larger is better",
    ),
    (
        "excitation ratio",
        "how much less the identification poses excite a direction of the parameters than an "
        'average configuration of the workspace does ("the weakest direction 567x less"): the workspace prior '
        "shrinks such directions",
    ),
    ("flagged pose", f"a pose whose calibrated error is more than {FLAG_FACTOR:g} times its set's RMS"),
    (
        "outlier",
        "an observation whose residual the noise cannot explain (more than ten robust standard deviations and "
        "beyond the chi-square quantile of its rows): a mis-measurement; --loss auto down-weights it (Cauchy loss)",
    ),
    ("AP, RP", "ISO 9283 pose accuracy (model vs barycentre of repeated measurements) and repeatability"),
)


def glossary_section() -> list[str]:
    """The words of the report, explained."""
    return ["", "## Glossary", ""] + [f"- **{term}**: {text}." for term, text in GLOSSARY]
