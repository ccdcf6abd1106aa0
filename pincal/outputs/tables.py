"""Console tables of a calibration, in mm and mrad (what people read).

For the linkage with the paper preset they carry the paper's names and values: Table 3 (RMS
errors on the identification poses), Table 4 (parameters), Table 5 (verification poses). For
any other robot or preset the same tables are named for what they hold.

One sign convention everywhere (tables, report, plots): **change = updated - nominal**, the
correction the calibration applies. (The paper's Table 4 prints nominal - updated; its values
are shown as "paper updated", so nothing compares across the two signs.)

Every parameter without a standard deviation says why (``fixed``, ``not identifiable``,
``at a bound``, ``released``, ``dependent group member``): :meth:`CalibrationResult.std_note`.
"""

from __future__ import annotations

from pincal.calibration.notes import by_owner
from pincal.calibration.results import CalibrationResult
from pincal.kinds.errors import ErrorStats
from pincal.model.paper_data import PAPER_RMS, PAPER_UPDATED

MM = 1e3
MRAD = 1e3


def scale(unit: str) -> tuple[float, str]:
    """Factor and unit for people: m -> mm, rad -> mrad, rad/Nm -> mrad/Nm, m/N -> mm/N."""
    if unit == "rad/Nm":
        return MRAD, "mrad/Nm"
    if unit == "m/N":
        return MM, "mm/N"
    return (MM, "mm") if unit == "m" else (MRAD, "mrad")


def rms_rows(pair: tuple[ErrorStats, ErrorStats], paper: dict | None) -> list[tuple[str, list[str]]]:
    """Label and formatted cells (before, after[, paper before, paper after]) of each RMS row.

    Shared by the console tables and the report, which only lay the cells out differently.
    """
    before, after = pair
    cells = [f"{before.rms_translation * MM:.3f}", f"{after.rms_translation * MM:.3f}"]
    if paper:
        cells += [f"{paper['before'][0] * MM:.3f}", f"{paper['after'][0] * MM:.3f}"]
    rows = [("RMS translation (mm)", cells)]
    if after.rms_rotation is not None and before.rms_rotation is not None:
        cells = [f"{before.rms_rotation * MRAD:.3f}", f"{after.rms_rotation * MRAD:.3f}"]
        if paper:
            cells += [f"{paper['before'][1] * MRAD:.3f}", f"{paper['after'][1] * MRAD:.3f}"]
        rows.append(("RMS orientation (mrad)", cells))
    return rows


def improvement(pair: tuple[ErrorStats, ErrorStats]) -> str:
    """``improvement: translation x %, rotation y %`` (negative: worse than nominal)."""
    before, after = pair
    t_gain = 100 * (1 - after.rms_translation / before.rms_translation) if before.rms_translation else 0.0
    text = f"improvement: translation {t_gain:.1f} %"
    if after.rms_rotation is not None and before.rms_rotation:
        text += f", rotation {100 * (1 - after.rms_rotation / before.rms_rotation):.1f} %"
    return text


def _rms_lines(pair: tuple[ErrorStats, ErrorStats], paper: dict | None, cols: tuple[str, str]) -> list[str]:
    widths = (12, 12, 20, 18)
    heads = [cols[0], cols[1]] + ([f"paper {cols[0]}", f"paper {cols[1]}"] if paper else [])
    lines = [f"{'':32s}" + "".join(f"{h:>{w}s}" for h, w in zip(heads, widths, strict=False))]
    for label, cells in rms_rows(pair, paper):
        lines.append(f"{label:32s}" + "".join(f"{c:>{w}s}" for c, w in zip(cells, widths, strict=False)))
    lines.append(improvement(pair))
    return lines


def error_rows(pair: tuple[ErrorStats, ErrorStats]) -> list[tuple[str, list[str]]]:
    """Rows ``(label, [before, after])`` of RMS, 95th percentile and maximum, then RMS per axis (mm, mrad)."""
    rows = []
    for rotation, unit in ((False, "mm"), (True, "mrad")):
        if rotation and pair[0].rotation is None:
            continue
        what = "rotation" if rotation else "translation"
        for stat, fn in (
            ("RMS", lambda e, r=rotation: e.rms_rotation if r else e.rms_translation),
            ("95th percentile", lambda e, r=rotation: e.percentile(95, r)),
            ("max", lambda e, r=rotation: e.maximum(r)),
        ):
            rows.append((f"{what} {stat} ({unit})", [f"{(fn(e) or 0.0) * 1e3:.3f}" for e in pair]))
    axes_before, axes_after = pair[0].axis_rms(), pair[1].axis_rms()
    for axis in axes_before:
        unit = "mm" if axis in "xyz" else "mrad"
        rows.append((f"RMS {axis} ({unit})", [f"{axes_before[axis] * 1e3:.3f}", f"{axes_after[axis] * 1e3:.3f}"]))
    return rows


def _set_title(result: CalibrationResult, paper: bool, verification: bool) -> str:
    pair = result.verification if verification else result.identification
    assert pair is not None
    n, what = pair[1].poses, pair[1].what
    role = "verification" if verification else "identification"
    if paper:
        number = 5 if verification else 3
        return f"Table {number}  Root-mean-square errors of the platform pose ({n} {role} poses)"
    if what == "observations":
        counts = _counts(result, verification)
        return f"{role.capitalize()} ({counts}): errors in metres"
    return f"{role.capitalize()} {what} ({n}): errors of the measured frame"


def _counts(result: CalibrationResult, verification: bool) -> str:
    """``2795 plane observations at 60 configurations, ...`` of the identification's (or verification's) blocks."""
    blocks = [b for b in result.blocks if b.name.startswith("verification") == verification]
    parts = [f"{b.observations} {b.kind} observations at {b.configurations} configurations" for b in blocks]
    return ", ".join(parts) or "observations"


def table3(result: CalibrationResult, paper: bool = False) -> str:
    """RMS errors on the identification poses (the paper's Table 3)."""
    lines = [_set_title(result, paper, False)]
    lines += _rms_lines(result.identification, PAPER_RMS["identification"] if paper else None, ("Initial", "Final"))
    return "\n".join(lines)


def table5(result: CalibrationResult, paper: bool = False) -> str:
    """RMS errors on the verification poses (the paper's Table 5)."""
    if result.verification is None:
        return ("Table 5" if paper else "Verification") + "  (no verification data given: use --verify)"
    lines = [_set_title(result, paper, True)]
    lines += _rms_lines(result.verification, PAPER_RMS["verification"] if paper else None, ("Nominal", "Calibrated"))
    return "\n".join(lines)


def error_table(result: CalibrationResult) -> str:
    """Per set: RMS, 95th percentile, maximum and RMS per axis, before and after (mm, mrad)."""
    sets = [("identification", result.identification)]
    if result.verification is not None:
        sets.append(("verification", result.verification))
    head = f"{'Errors per axis':32s}" + "".join(f"{n[:5] + ' ' + c:>14s}" for n, _ in sets for c in ("before", "after"))
    per_set = [dict(error_rows(pair)) for _, pair in sets]
    labels = list(dict.fromkeys(label for rows in per_set for label in rows))
    lines = [head]
    for label in labels:  # a row a set lacks (an axis, a rotation) is blank in its columns
        cells = [c for rows in per_set for c in rows.get(label, ["-", "-"])]
        lines.append(f"{label:32s}" + "".join(f"{c:>14s}" for c in cells))
    lines.append("  x y z in the measurement frame, rx ry rz in the predicted measured frame")
    return "\n".join(lines)


def block_table(result: CalibrationResult) -> str:
    """Each measurement block's RMS before and after, in its own unit (mm or px)."""
    lines = ["Measurement blocks (RMS of each observation's residual norm)", ""]
    lines.append(
        f"  {'block':24s} {'kind':8s} {'obs':>6s} {'configs':>8s} {'sigma':>10s} {'before':>10s} {'after':>10s}"
    )
    for b in result.blocks:
        k = 1e3 if b.unit == "m" else 1.0
        unit = "mm" if b.unit == "m" else "px"
        sigma = "-" if b.sigma is None else f"{b.sigma * k:.4g}"
        lines.append(
            f"  {b.name:24s} {b.kind:8s} {b.observations:6d} {b.configurations:8d} {sigma:>10s} "
            f"{b.before * k:10.4f} {b.after * k:10.4f} {unit}"
        )
    return "\n".join(lines)


def flags(result: CalibrationResult, name: str) -> str:
    """Flags of a parameter: ``fixed``, ``not-identifiable``, ``dependent``, ``AT-BOUND``."""
    p = result.parameters[name]
    out = []
    if not p.free:
        out.append("fixed")
    elif name in result.released:
        out.append("dependent")
    elif name not in result.identifiability.identifiable:
        out.append("not-identifiable")
    if name in result.at_bound:
        out.append("rigid" if name in result.rigid else "AT-BOUND")
    return ",".join(out)


def table4(result: CalibrationResult, paper: bool = False, show_fixed: bool = False) -> str:
    """Nominal and identified parameters, change = updated - nominal, std (or why none) and flags."""
    ps = result.parameters
    ident = result.identification[1]
    title = "Table 4  Nominal and identified parameters" if paper else "Parameters: nominal and identified"
    lines = [f"{title} ({ident.poses} {ident.what}); change = updated - nominal; mm and mrad"]
    head = f"{'Parameter':30s}{'Nominal':>12s}{'Updated':>12s}{'Change':>11s}{'Std':>10s}  {'Flags':18s}"
    if paper:
        head += f"{'paper upd.':>11s}"
    lines.append(head)
    hidden = [] if show_fixed else unidentified(result)
    for i, p in enumerate(ps):
        if (not p.free and not show_fixed) or p.name in hidden:
            continue
        k, unit = scale(p.unit)
        nom, val = result.nominal[i] * k, result.values[i] * k
        std = result.std.get(p.name)
        std_s = f"{std * k:10.3g}" if std is not None else f"{'-':>10s}"
        note = result.std_note(p.name)
        row = (
            f"{p.name + ' (' + unit + ')':30s}{nom:12.3f}{val:12.3f}{val - nom:11.3f}{std_s}  "
            f"{flags(result, p.name):18s}"
        )
        if paper:
            row += f"{PAPER_UPDATED[p.name] * k:11.3f}" if p.name in PAPER_UPDATED else f"{'':11s}"
        if note and not flags(result, p.name):
            row += f"  (no std: {note})"
        lines.append(row)
    if hidden:
        lines.append(
            f"not identifiable, held at their nominal values ({len(hidden)}; --show-fixed lists them as rows):"
        )
        lines += [f"  {line}" for line in by_owner(hidden, ps)]
    return "\n".join(lines)


def unidentified(result: CalibrationResult) -> list[str]:
    """Free parameters fixed as not identifiable (not released again), in the set's order."""
    fixed = set(result.identifiability.fixed) - set(result.released)
    return [p.name for p in result.parameters if p.free and p.name in fixed]


def identifiability_summary(result: CalibrationResult, detail: bool = False) -> str:
    """Rank, condition number, observability, dependent groups, bound hits, correlations.

    ``detail``: every dependent group on its own line (else one line counts them).
    """
    ident = result.identifiability
    lines = ["Identifiability (scaled identification Jacobian; rad columns / L)"]
    lines.append(
        f"  free {len(ident.names)}, rank {ident.rank}, condition number "
        f"{ident.condition_number:.4g}, O1 {ident.O1:.4g}, O3 {ident.O3:.4g}, O4 {ident.O4:.4g}"
    )
    fixed = [g for g in ident.groups if g[0] not in result.released]
    if fixed and not detail:
        lines.append(
            f"  fixed {len(fixed)} not identifiable parameters, each with its dependent group "
            "(--verbose lists them; the result JSON's identifiability.dependent_groups)"
        )
    for g in ident.groups:
        if g[0] not in result.released and not detail:
            continue
        if g[0] in result.released:
            lines.append(
                f"  released {g[0]} (a partner hit a bound): dependent group {{{', '.join(g)}}}, "
                "solved by minimum-norm steps"
            )
        else:
            lines.append(f"  fixed {g[0]}: not identifiable, dependent group {{{', '.join(g)}}}")
    hits = [n for n in result.at_bound if n not in result.rigid]
    if hits:
        lines.append(f"  at a bound (bound-limited estimates): {', '.join(hits)}")
    if result.rigid:
        lines.append(f"  rigid (compliance 0, a bound): {', '.join(result.rigid)}")
    for a, b, c in result.uncertainty.high_pairs[:12]:
        lines.append(f"  high correlation {a} ~ {b}: {c:+.3f}")
    if len(result.uncertainty.high_pairs) > 12:
        lines.append(f"  ... {len(result.uncertainty.high_pairs) - 12} more pairs with |corr| > 0.9")
    sol = result.solver
    lines.append(
        f"Solver {sol.method}: {'converged' if sol.converged else 'NOT converged'} ({sol.status}) "
        f"in {sol.iterations} iterations, {sol.seconds * 1e3:.1f} ms"
    )
    noise = result.noise
    if noise is not None and noise.whitened and noise.dof > 0:
        lines.append(
            f"Noise model: chi-square per degree of freedom {noise.ratio:.3g} over {noise.dof} ({noise.verdict}); "
            + "; ".join(noise.model)
        )
    return "\n".join(lines)


def all_tables(result: CalibrationResult, paper: bool = False, show_fixed: bool = False, detail: bool = False) -> str:
    """The RMS tables, the parameter table, the errors per axis and the identifiability summary."""
    parts = [table3(result, paper), table4(result, paper, show_fixed), table5(result, paper), error_table(result)]
    parts.append(identifiability_summary(result, detail))
    concerns = result.concerns()
    if concerns:
        parts.append("\n".join(f"WARNING: {c}" for c in concerns))
    return "\n\n".join(parts)
