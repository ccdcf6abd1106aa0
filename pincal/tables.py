"""The paper's three tables, in its shape, in mm and rad (what people read).

Table 3: RMS errors before/after on the identification poses; Table 4: nominal, identified,
change, standard deviation and flags per parameter; Table 5: RMS errors on the verification
poses. The paper's "Change" column is ``nominal - updated`` (X: 1095.231 -> 1081.263 is
+13.968); pincal keeps that sign so the columns compare.
"""

from __future__ import annotations

from pincal.paper_data import PAPER_RMS, PAPER_UPDATED
from pincal.results import CalibrationResult, ErrorStats

MM = 1e3


def _scale(unit: str) -> tuple[float, str]:
    return (MM, "mm") if unit == "m" else (1.0, "rad")


def rms_rows(pair: tuple[ErrorStats, ErrorStats], paper: dict | None) -> list[tuple[str, list[str]]]:
    """Label and formatted cells (before, after[, paper before, paper after]) of each RMS row.

    Shared by the console tables and the report, which only lay the cells out differently.
    """
    before, after = pair
    cells = [f"{before.rms_translation * MM:.3f}", f"{after.rms_translation * MM:.3f}"]
    if paper:
        cells += [f"{paper['before'][0] * MM:.3f}", f"{paper['after'][0] * MM:.3f}"]
    rows = [("RMS Error - Translation (mm)", cells)]
    if after.rms_rotation is not None and before.rms_rotation is not None:
        cells = [f"{before.rms_rotation:.4f}", f"{after.rms_rotation:.4f}"]
        if paper:
            cells += [f"{paper['before'][1]:.3f}", f"{paper['after'][1]:.3f}"]
        rows.append(("RMS Error - Orientation (rad)", cells))
    return rows


def _rms_rows(pair: tuple[ErrorStats, ErrorStats], paper: dict | None, cols: tuple[str, str]) -> list[str]:
    before, after = pair
    widths = (12, 12, 20, 18)
    heads = [cols[0], cols[1]] + ([f"paper {cols[0]}", f"paper {cols[1]}"] if paper else [])
    lines = [f"{'':32s}" + "".join(f"{h:>{w}s}" for h, w in zip(heads, widths, strict=False))]
    for label, cells in rms_rows(pair, paper):
        lines.append(f"{label:32s}" + "".join(f"{c:>{w}s}" for c, w in zip(cells, widths, strict=False)))
    t_gain = 100 * (1 - after.rms_translation / before.rms_translation) if before.rms_translation else 0
    gain = f"improvement: translation {t_gain:.1f} %"
    if after.rms_rotation is not None and before.rms_rotation:
        gain += f", rotation {100 * (1 - after.rms_rotation / before.rms_rotation):.1f} %"
    lines.append(gain)
    return lines


def table3(result: CalibrationResult, paper: bool = False) -> str:
    """Table 3: RMS errors on the identification poses."""
    n = result.identification[1].poses
    lines = [f"Table 3  Root-mean-square errors of the platform pose ({n} identification poses)"]
    lines += _rms_rows(result.identification, PAPER_RMS["identification"] if paper else None, ("Initial", "Final"))
    return "\n".join(lines)


def table5(result: CalibrationResult, paper: bool = False) -> str:
    """Table 5: RMS errors on the verification poses."""
    if result.verification is None:
        return "Table 5  (no verification poses given: use --verify)"
    n = result.verification[1].poses
    lines = [f"Table 5  Root-mean-square errors of the platform pose ({n} verification poses)"]
    lines += _rms_rows(result.verification, PAPER_RMS["verification"] if paper else None, ("Nominal", "Calibrated"))
    return "\n".join(lines)


def flags(result: CalibrationResult, name: str) -> str:
    """Flags of a parameter: ``fixed``, ``not-identifiable``, ``AT-BOUND``."""
    p = result.parameters[name]
    out = []
    if not p.free:
        out.append("fixed")
    elif name in result.released:
        out.append("dependent")
    elif name not in result.identifiability.identifiable:
        out.append("not-identifiable")
    if name in result.at_bound:
        out.append("AT-BOUND")
    return ",".join(out)


def table4(result: CalibrationResult, paper: bool = False, show_fixed: bool = False) -> str:
    """Table 4: nominal and identified parameters, with std and flags."""
    ps = result.parameters
    n = result.identification[1].poses
    lines = [f"Table 4  Nominal and identified parameters ({n} poses); change = nominal - updated"]
    head = f"{'Parameter':18s}{'Nominal':>12s}{'Updated':>12s}{'Change':>11s}{'Std':>10s}  {'Flags':18s}"
    if paper:
        head += f"{'paper upd.':>11s}"
    lines.append(head)
    for i, p in enumerate(ps):
        if not p.free and not show_fixed:
            continue
        k, unit = _scale(p.unit)
        nom, val = result.nominal[i] * k, result.values[i] * k
        std = result.std.get(p.name)
        std_s = f"{std * k:10.3g}" if std is not None else f"{'-':>10s}"
        digits = 3
        row = (
            f"{p.name + ' (' + unit + ')':18s}{nom:12.{digits}f}{val:12.{digits}f}"
            f"{nom - val:11.{digits}f}{std_s}  {flags(result, p.name):18s}"
        )
        if paper and p.name in PAPER_UPDATED:
            row += f"{PAPER_UPDATED[p.name] * k:11.3f}"
        lines.append(row)
    return "\n".join(lines)


def identifiability_summary(result: CalibrationResult) -> str:
    """Rank, condition number, observability, dependent groups, bound hits, correlations."""
    ident = result.identifiability
    lines = ["Identifiability (scaled identification Jacobian; rad columns / L)"]
    lines.append(
        f"  free {len(ident.names)}, rank {ident.rank}, condition number "
        f"{ident.condition_number:.4g}, O1 {ident.O1:.4g}, O3 {ident.O3:.4g}, O4 {ident.O4:.4g}"
    )
    for g in ident.groups:
        if g[0] in result.released:
            lines.append(
                f"  released {g[0]} (a partner hit a bound): dependent group {{{', '.join(g)}}}, "
                "solved by minimum-norm steps"
            )
        else:
            lines.append(f"  fixed {g[0]}: not identifiable, dependent group {{{', '.join(g)}}}")
    if result.at_bound:
        lines.append(f"  at a bound (bound-limited estimates): {', '.join(result.at_bound)}")
    for a, b, c in result.uncertainty.high_pairs[:12]:
        lines.append(f"  high correlation {a} ~ {b}: {c:+.3f}")
    if len(result.uncertainty.high_pairs) > 12:
        lines.append(f"  ... {len(result.uncertainty.high_pairs) - 12} more pairs with |corr| > 0.9")
    sol = result.solver
    lines.append(
        f"Solver {sol.method}: {'converged' if sol.converged else 'NOT converged'} ({sol.status}) "
        f"in {sol.iterations} iterations, {sol.seconds * 1e3:.1f} ms"
    )
    return "\n".join(lines)


def all_tables(result: CalibrationResult, paper: bool = False) -> str:
    """Tables 3, 4, 5 and the identifiability summary."""
    return "\n\n".join(
        [table3(result, paper), table4(result, paper), table5(result, paper), identifiability_summary(result)]
    )
