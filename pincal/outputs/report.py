"""Calibration reports: Markdown and a self-contained HTML page with matplotlib plots.

The report says first whether the calibration helped (a loud warning when the solver did not
converge or the calibrated model is worse than nominal on the verification poses), then: the
RMS tables (the paper's Tables 3 and 5 for the linkage's paper preset, generic names
otherwise), the errors per axis with the 95th percentile and the maximum, the parameters
(change = updated - nominal, every empty std saying why), the identifiability summary, the
model choice of ``--preset auto``, the workspace prior, the provenance (inputs with sha256,
version, date) and the plots of :mod:`pincal.outputs.plots`. Units for people: mm, mrad. When a viewer
page sits beside the report, the report links to it.
"""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from pincal.calibration.notes import by_owner
from pincal.calibration.results import CalibrationResult
from pincal.calibration.selection import PresetChoice
from pincal.estimation.identifiability import describe_group
from pincal.io.progress import track
from pincal.model.paper_data import PAPER_RMS, PAPER_UPDATED
from pincal.outputs.diagnosis import (
    glossary_section,
    iso_section,
    spatial_sets,
    steps_section,
    verdict_section,
    worst_section,
)
from pincal.outputs.plots import (
    plot_correlation,
    plot_errors,
    plot_excitation,
    plot_histograms,
    plot_parameters,
    plot_spectrum,
)
from pincal.outputs.plots_spatial import plot_error_map, plot_errors_by_joint
from pincal.outputs.tables import error_rows, flags, improvement, rms_rows, scale, unidentified

if TYPE_CHECKING:
    from pincal.calibration.pipeline import Calibration


def _rms_table(pair, paper_key: str | None, heads: tuple[str, str]) -> list[str]:
    paper = PAPER_RMS.get(paper_key) if paper_key else None
    cols = list(heads) + ([f"paper {heads[0]}", f"paper {heads[1]}"] if paper else [])
    lines = ["| | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for label, cells in rms_rows(pair, paper):
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines + ["", improvement(pair) + "."]


def _header(result: CalibrationResult, extra: str) -> list[str]:
    robot = result.model.robot
    n_id = result.identification[1].poses
    lines = [f"# Calibration report: {robot.name}, preset {result.parameters.name}", ""]
    for concern in result.concerns():
        lines += [f"> **Warning: the calibration did not help.** {concern}", ""]
    lines.append(
        f"Measured frame `{robot.frame}`; {n_id} identification poses"
        + (f", {result.verification[1].poses} verification poses." if result.verification else ".")
    )
    lines.append(
        f"Solver {result.solver.method}: {'converged' if result.solver.converged else 'NOT converged'} "
        f"({result.solver.status}) in {result.solver.iterations} iterations, "
        f"{result.solver.seconds * 1e3:.1f} ms. Rotation errors weigh {result.model.length} m/rad."
    )
    return lines + (["", extra] if extra else [])


def _rms_sections(result: CalibrationResult, paper: bool) -> list[str]:
    n = result.identification[1].poses
    title = f"Table 3 - identification poses ({n})" if paper else f"Identification poses ({n})"
    lines = ["", f"## {title}", ""]
    lines += _rms_table(result.identification, "identification" if paper else None, ("initial", "final"))
    if result.verification is not None:
        n = result.verification[1].poses
        title = f"Table 5 - verification poses ({n})" if paper else f"Verification poses ({n})"
        lines += ["", f"## {title}", ""]
        lines += _rms_table(result.verification, "verification" if paper else None, ("nominal", "calibrated"))
    return lines


def _errors_section(result: CalibrationResult) -> list[str]:
    sets = [("identification", result.identification)]
    if result.verification is not None:
        sets.append(("verification", result.verification))
    heads = [f"{name} {c}" for name, _ in sets for c in ("nominal", "calibrated")]
    rows: dict[str, list[str]] = {}
    for _, pair in sets:
        for label, cells in error_rows(pair):
            rows.setdefault(label, []).extend(cells)
    lines = ["", "## Errors per axis", ""]
    lines.append(
        "Norms of the position and rotation errors (RMS, 95th percentile, maximum) and the RMS of each "
        "component: x y z in the measurement frame, rx ry rz in the predicted measured frame."
    )
    lines += ["", "| | " + " | ".join(heads) + " |", "|---|" + "---:|" * len(heads)]
    lines += [f"| {label} | " + " | ".join(cells) + " |" for label, cells in rows.items()]
    return lines


def _parameter_section(result: CalibrationResult, paper: bool) -> list[str]:
    lines = [
        "",
        "## Table 4 - parameters" if paper else "## Parameters",
        "",
        "Change = updated - nominal (the correction applied"
        + ("; the paper's Table 4 prints the opposite sign" if paper else "")
        + "). Std: one standard deviation; an empty one says why.",
        "",
    ]
    head = "| parameter | unit | nominal | updated | change | std | flags |" + (" paper updated |" if paper else "")
    lines += [head, "|---|---|---:|---:|---:|---:|---|" + ("---:|" if paper else "")]
    hidden = unidentified(result)
    for i, p in enumerate(result.parameters):
        if not p.free or p.name in hidden:
            continue
        k, unit = scale(p.unit)
        std = result.std.get(p.name)
        cell = f"{std * k:.3g}" if std is not None else f"- ({result.std_note(p.name)})"
        row = (
            f"| {p.name} | {unit} | {result.nominal[i] * k:.3f} | {result.values[i] * k:.3f} | "
            f"{(result.values[i] - result.nominal[i]) * k:.3f} | {cell} | {flags(result, p.name)} |"
        )
        if paper:
            row += f" {PAPER_UPDATED[p.name] * k:.3f} |" if p.name in PAPER_UPDATED else " |"
        lines.append(row)
    if hidden:
        lines += [
            "",
            f"Not identifiable from these data, held at their nominal values ({len(hidden)}; each dependent group "
            "in the Identifiability section):",
            "",
        ]
        lines += [f"- {line}" for line in by_owner(hidden, result.parameters)]
    return lines


def _identifiability_section(result: CalibrationResult) -> list[str]:
    ident = result.identifiability
    lines = [
        "",
        "## Identifiability",
        "",
        f"- free parameters {len(ident.names)}, rank {ident.rank}, condition number "
        f"{ident.condition_number:.4g} (identifiable subset, scaled columns)",
        f"- observability indices: O1 {ident.O1:.4g}, O3 {ident.O3:.4g}, O4 {ident.O4:.4g}",
    ]
    fixed = [g for g in ident.groups if g[0] not in result.released]
    if fixed:
        lines += ["", "| held at nominal | dependent group (what it trades off with) |", "|---|---|"]
        lines += [f"| `{g[0]}` | {describe_group(g, result.parameters)} |" for g in fixed]
        lines.append("")
    for g in ident.groups:
        if g[0] in result.released:
            members = ", ".join(f"`{n}`" for n in g)
            lines.append(
                f"- released `{g[0]}` (fixing it made a partner hit a bound); dependent group: {members}, "
                "solved by minimum-norm steps within the bounds"
            )
    hits = [n for n in result.at_bound if n not in result.rigid]
    if hits:
        lines.append(f"- ended at a bound (bound-limited estimates): {', '.join(f'`{n}`' for n in hits)}")
    if result.rigid:
        lines.append(f"- rigid (a joint compliance of 0): {', '.join(f'`{n}`' for n in result.rigid)}")
    for a, b, c in result.uncertainty.high_pairs:
        lines.append(f"- high correlation `{a}` ~ `{b}`: {c:+.3f}")
    return lines


def _choice_section(choice: PresetChoice) -> list[str]:
    lines = [
        "",
        "## Model choice (--preset auto)",
        "",
        f"{choice.folds}-fold cross-validation on the {choice.poses} identification poses (the verification poses "
        "are not used): held-out RMS errors; the simplest model within one standard error (paired) of the best "
        f"is chosen: **{choice.chosen}**" + (" with the workspace prior." if choice.regularize == "workspace" else "."),
        "",
        "| model | free | held-out translation (mm) | held-out rotation (mrad) | "
        + ("whitened (-)" if choice.whitened else "weighted (mm)")
        + " | chosen |",
        "|---|---:|---:|---:|---:|---|",
    ]
    return lines + ["| " + " | ".join(cells) + " |" for cells in choice.rows()]


def _provenance_section(document: dict) -> list[str]:
    locked = document.get("locked_joints") or {}
    lines = [
        "",
        "## Provenance",
        "",
        f"- pincal {document.get('pincal_version', '?')}, {document.get('created', '?')}",
        f"- robot `{document.get('robot_source', document.get('robot'))}`, measured frame `{document.get('frame')}`",
        f"- preset `{document.get('preset_source', document.get('preset'))}`; "
        f"{'positions only' if document.get('position_only') else 'full poses'}; "
        + (f"joints held at 0: {', '.join(f'`{j}`' for j in locked)}" if locked else "no joint held"),
    ]
    inputs = document.get("inputs") or []
    if inputs:
        lines += ["", "| input | file | sha256 |", "|---|---|---|"]
        lines += [f"| {i['role']} | `{i['path']}` | `{i['sha256'][:16]}` |" for i in inputs]
    return lines


PLOT_TITLES = {
    "map": "Where the errors are",
    "joints": "Errors against each joint",
    "errors": "Error per pose, worst first",
    "histograms": "Error histograms",
    "parameters": "Parameter changes (updated - nominal, +-2 sigma)",
    "correlation": "Correlations",
    "spectrum": "Singular-value spectrum",
    "excitation": "Workspace prior: excitation and shrinkage",
}


def report_markdown(
    result: CalibrationResult,
    images: dict[str, str],
    paper: bool,
    extra: str = "",
    *,
    document: dict | None = None,
    choice: PresetChoice | None = None,
    viewer: str | None = None,
    calibration: Calibration | None = None,
) -> str:
    """The report as Markdown; ``images`` maps plot keys to file names (see :func:`render_report`)."""
    sets = spatial_sets(calibration) if calibration is not None else []
    labels = calibration.labels() if calibration is not None else None
    lines = _header(result, extra)
    lines += verdict_section(result.verdict(labels), viewer, _view_command(document), result)
    label = (
        None if choice is None else choice.chosen + (" + workspace prior" if choice.regularize == "workspace" else "")
    )
    lines += steps_section(result, calibration, None if label is None else f"{label} (chosen by cross-validation)")
    if sets:
        lines += worst_section(sets, images, result.outliers)
    lines += _rms_sections(result, paper) + _errors_section(result)
    if sets:
        lines += iso_section(sets)
    lines += _parameter_section(result, paper) + _identifiability_section(result)
    if choice is not None:
        lines += _choice_section(choice)
    if result.workspace_prior is not None:
        lines += ["", "## Regularisation", "", f"- {result.workspace_prior.summary()}."]
    notes = result.notes()
    if notes:
        lines += ["", "## Notes of the calibration", ""] + [f"- {w}" for w in notes]
    lines += glossary_section()
    if document is not None:
        lines += _provenance_section(document)
    lines += ["", "## Plots", ""]
    for key, title in PLOT_TITLES.items():
        if key in images and key not in ("map", "joints"):
            lines += [f"### {title}", "", f"![{title}]({images[key]})", ""]
    return "\n".join(lines) + "\n"


def _view_command(document: dict | None) -> str | None:
    """``pincal view result.json --poses ...`` from the result's inputs (None without them)."""
    if not document:
        return None
    poses = [i["path"] for i in document.get("inputs") or [] if i.get("role", "").startswith(("poses", "verify"))]
    return "pincal view RESULT.json" + (" --poses " + " ".join(poses) if poses else "")


def _inline(text: str) -> str:
    t = html.escape(text, quote=False)
    t = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)
    t = re.sub(r"\[([^\]]+)\]\(([^)\s]+)\)", lambda m: f'<a href="{html.escape(m[2])}">{m[1]}</a>', t)
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", t)


def _html_block(lines: list[str], i: int, inline: dict[str, str]) -> tuple[str, int]:
    """The HTML of the block starting at ``lines[i]`` and the index after it."""
    line = lines[i]
    if line.startswith("#"):
        level = len(line) - len(line.lstrip("#"))
        return f"<h{level}>{_inline(line[level:].strip())}</h{level}>", i + 1
    if line.startswith("|"):
        rows = []
        while i < len(lines) and lines[i].startswith("|"):
            rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
            i += 1
        out = ["<table><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in rows[0]) + "</tr>"]
        out += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in rows[2:]]
        return "\n".join(out) + "</table>", i
    if line.startswith("- "):
        items = []
        while i < len(lines) and lines[i].startswith("- "):
            items.append(f"<li>{_inline(lines[i][2:])}</li>")
            i += 1
        return "<ul>" + "".join(items) + "</ul>", i
    if line.startswith("> "):
        return f'<div class="warning">{_inline(line[2:])}</div>', i + 1
    if line.startswith("!["):
        alt, src = line[2:].split("](")
        src = src.rstrip(")")
        return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{inline[src]}">', i + 1
    return (f"<p>{_inline(line)}</p>" if line.strip() else ""), i + 1


STYLE = (
    "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222;padding:0 1em}"
    "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px}"
    "td{text-align:right}td:first-child{text-align:left}img{max-width:100%}code{background:#f3f3f3}"
    ".warning{background:#fde8e8;border-left:6px solid #c0392b;padding:.6em 1em;margin:1em 0;font-size:1.1em}"
)


def _md_to_html(md: str, images: dict[str, bytes], names: dict[str, str]) -> str:
    """A small Markdown subset (headings, tables, lists, warnings, links, images, paragraphs) to HTML."""
    inline = {names[k]: base64.b64encode(v).decode() for k, v in images.items()}
    lines = md.splitlines()
    out, i = [], 0
    while i < len(lines):
        block, i = _html_block(lines, i, inline)
        if block:
            out.append(block)
    return (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>pincal report</title>"
        f"<style>{STYLE}</style></head><body>" + "\n".join(out) + "</body></html>\n"
    )


#: The files a report folder holds (relative paths), the excitation plot only with a workspace prior.
REPORT_FILES = ("report.md", "report.html", *(f"plots/{k}.png" for k in PLOT_TITLES))


def render_report(
    result: CalibrationResult,
    paper: bool = False,
    extra: str = "",
    plots: str = "plots",
    *,
    document: dict | None = None,
    choice: PresetChoice | None = None,
    viewer: str | None = None,
    calibration: Calibration | None = None,
) -> dict[str, bytes]:
    """The report's files: ``report.md``, ``report.html`` (self-contained) and the plot PNGs.

    Args:
        result: The calibration result.
        paper: Name the tables as the paper does and show its values (the linkage, paper preset).
        extra: Markdown inserted after the header (the demo's protocol comparison).
        plots: Folder of the plot files, relative to the report.
        document: The result JSON (its provenance section: inputs, version, date).
        choice: The comparison of ``--preset auto``.
        viewer: Relative link to a viewer page beside the report.
        calibration: The pipeline run (its pose sets: the worst poses, the errors against the
            joints, the map, ISO 9283; its setup: the registered base and tool).

    Returns:
        Relative path -> content, to be written into the report folder.
    """
    sets = spatial_sets(calibration) if calibration is not None else []
    plots_of: dict[str, Callable[[], bytes]] = {}
    if sets:
        plots_of["map"] = lambda: plot_error_map(sets)
        plots_of["joints"] = lambda: plot_errors_by_joint(sets)
    plots_of |= {
        "errors": lambda: plot_errors(result),
        "histograms": lambda: plot_histograms(result),
        "parameters": lambda: plot_parameters(result),
        "correlation": lambda: plot_correlation(result),
        "spectrum": lambda: plot_spectrum(result),
    }
    if result.workspace_prior is not None:
        plots_of["excitation"] = lambda: plot_excitation(result)
    images = {key: draw() for key, draw in track(list(plots_of.items()), "report: plots", unit="plot")}
    names = {k: f"{plots}/{k}.png" for k in images}
    files = {names[k]: data for k, data in images.items()}
    md = report_markdown(
        result, names, paper, extra, document=document, choice=choice, viewer=viewer, calibration=calibration
    )
    files["report.md"] = md.encode("utf-8")
    files["report.html"] = _md_to_html(md, images, names).encode("utf-8")
    return files


def write_report(
    result: CalibrationResult,
    folder: str | Path,
    paper: bool = False,
    extra: str = "",
    plots: str = "plots",
    **options: object,
) -> dict[str, Path]:
    """Write the report (:func:`render_report`, ``options`` passed on) into ``folder``, all files or none.

    ``folder`` is created if its parent exists.

    Returns:
        Plot key (``errors``, ...), ``markdown`` and ``html`` -> the path written.
    """
    from pincal.io.transaction import Outputs

    folder = Path(folder)
    files = render_report(result, paper, extra, plots, **options)  # type: ignore[arg-type]
    outputs = Outputs()
    outputs.folder(folder, files)
    paths = {}
    with outputs.transaction():
        for rel, data in files.items():
            outputs.write_bytes(folder / rel, data)
            key = {"report.md": "markdown", "report.html": "html"}.get(rel, Path(rel).stem)
            paths[key] = folder / rel
    return paths


def parameters_csv(result: CalibrationResult) -> str:
    """The parameters as CSV (SI units)."""
    rows = ["name,kind,owner,unit,nominal,value,std,free,identifiable,at_bound,lower,upper"]
    for i, p in enumerate(result.parameters):
        std = result.std.get(p.name)
        rows.append(
            ",".join(
                [
                    p.name,
                    p.kind.value,
                    p.owner,
                    p.unit,
                    repr(float(result.nominal[i])),
                    repr(float(result.values[i])),
                    "" if std is None else repr(std),
                    str(p.free).lower(),
                    str(p.name in result.identifiability.identifiable).lower(),
                    str(p.name in result.at_bound).lower(),
                    repr(p.lower),
                    repr(p.upper),
                ]
            )
        )
    return "\n".join(rows) + "\n"
