"""Calibration reports: Markdown and a self-contained HTML page with matplotlib plots.

The report holds the paper's three tables, the identifiability summary (rank, condition
number, dependent groups, fixed parameters, bound hits, high correlations) and four plots:
error per pose before/after, error histograms, parameter changes with +-2 sigma bars, and the
singular-value spectrum of the scaled identification Jacobian. Units for people: mm, mrad.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pincal.io_utils import write_bytes
from pincal.paper_data import PAPER_RMS, PAPER_UPDATED
from pincal.results import CalibrationResult
from pincal.tables import flags, rms_rows

if TYPE_CHECKING:
    from matplotlib.figure import Figure

MM = 1e3


def _figure(figsize: tuple[float, float]) -> Figure:
    """A figure on its own Agg canvas: no pyplot, no global backend (a notebook keeps its own)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def plot_errors(result: CalibrationResult) -> bytes:
    """Translation and rotation error per pose, before and after, for each pose set."""
    sets = [("identification", result.identification)]
    if result.verification is not None:
        sets.append(("verification", result.verification))
    rot = result.identification[0].rotation is not None
    fig = _figure((6 * len(sets), 6 if rot else 3.2))
    axes = fig.subplots(2 if rot else 1, len(sets), squeeze=False)
    for c, (name, (before, after)) in enumerate(sets):
        x = np.arange(1, before.poses + 1)
        ax = axes[0, c]
        ax.plot(x, before.translation * MM, "o-", ms=3, label="nominal", color="tab:red")
        ax.plot(x, after.translation * MM, "o-", ms=3, label="calibrated", color="tab:blue")
        ax.set_title(f"{name}: translation error per pose")
        ax.set_xlabel("pose")
        ax.set_ylabel("|p_meas - p_pred| [mm]")
        ax.legend()
        ax.grid(alpha=0.3)
        if rot and before.rotation is not None and after.rotation is not None:
            ax = axes[1, c]
            ax.plot(x, before.rotation * MM, "o-", ms=3, label="nominal", color="tab:red")
            ax.plot(x, after.rotation * MM, "o-", ms=3, label="calibrated", color="tab:blue")
            ax.set_title(f"{name}: rotation error per pose")
            ax.set_xlabel("pose")
            ax.set_ylabel("|log3(R_pred^T R_meas)| [mrad]")
            ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def plot_histograms(result: CalibrationResult) -> bytes:
    """Histograms of the translation errors after calibration (and before, translucent)."""
    sets = [("identification", result.identification)]
    if result.verification is not None:
        sets.append(("verification", result.verification))
    fig = _figure((5 * len(sets), 3.2))
    axes = fig.subplots(1, len(sets), squeeze=False)
    for c, (name, (before, after)) in enumerate(sets):
        ax = axes[0, c]
        top = max(before.translation.max(), after.translation.max()) * MM
        bins = np.linspace(0, top, 25)
        ax.hist(before.translation * MM, bins=bins, alpha=0.4, color="tab:red", label="nominal")
        ax.hist(after.translation * MM, bins=bins, alpha=0.8, color="tab:blue", label="calibrated")
        ax.set_title(f"{name}: translation error")
        ax.set_xlabel("[mm]")
        ax.set_ylabel("poses")
        ax.legend()
    fig.tight_layout()
    return _png(fig)


def plot_parameters(result: CalibrationResult) -> bytes:
    """Identified change (value - nominal) of each free parameter with +-2 sigma bars."""
    ps = result.parameters
    groups: dict[str, list[int]] = {"m": [], "rad": []}
    for i, p in enumerate(ps):
        if p.free:
            groups[p.unit].append(i)
    panels = [(u, idx) for u, idx in groups.items() if idx]
    fig = _figure((6 * len(panels), 0.3 * max(len(i) for _, i in panels) + 1.5))
    axes = fig.subplots(1, len(panels), squeeze=False)
    for c, (unit, idx) in enumerate(panels):
        ax = axes[0, c]
        k = MM
        names = [ps.parameters[i].name for i in idx]
        change = (result.values[idx] - result.nominal[idx]) * k
        std = np.array([result.std.get(n, np.nan) for n in names]) * k
        y = np.arange(len(idx))
        colors = [
            "tab:orange" if n in result.at_bound else "tab:gray" if n not in result.std else "tab:blue" for n in names
        ]
        ax.barh(y, change, color=colors, alpha=0.7)
        ok = np.isfinite(std)
        ax.errorbar(change[ok], y[ok], xerr=2 * std[ok], fmt="none", ecolor="black", capsize=3)
        ax.set_yticks(y, names)
        ax.invert_yaxis()
        ax.axvline(0, color="black", lw=0.8)
        ax.set_xlabel("change [mm]" if unit == "m" else "change [mrad]")
        ax.set_title("identified - nominal, +-2 sigma (orange: at a bound, grey: no std, fixed or dependent)")
        ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return _png(fig)


def plot_spectrum(result: CalibrationResult) -> bytes:
    """Singular values of the scaled identification Jacobian (log scale) and the rank threshold."""
    ident = result.identifiability
    s = np.asarray(ident.singular_values)
    fig = _figure((6, 3.2))
    ax = fig.subplots()
    x = np.arange(1, s.size + 1)
    ax.semilogy(x, np.maximum(s, 1e-18), "o-")
    if s.size:
        ax.axhline(ident.rtol * s[0], color="tab:red", ls="--", label=f"rank threshold (rtol {ident.rtol:g})")
    ax.set_title(f"singular values: rank {ident.rank} of {s.size}, condition number {ident.condition_number:.3g}")
    ax.set_xlabel("index")
    ax.set_ylabel("singular value (scaled)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return _png(fig)


def plot_excitation(result: CalibrationResult) -> bytes:
    """Workspace prior: excitation ratio and shrink factor of each direction."""
    w = result.workspace_prior
    assert w is not None
    fig = _figure((6, 3.2))
    ax = fig.subplots()
    x = np.arange(1, w.excitation.size + 1)
    ax.semilogy(x, np.maximum(w.excitation, 1e-6), "o-", label="excitation ratio")
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set_xlabel("direction (weakest first)")
    ax.set_ylabel("workspace / identification excitation")
    ax2 = ax.twinx()
    ax2.plot(x, w.shrink, "s--", color="tab:orange", label="shrink factor")
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_ylabel("shrink factor")
    ax.set_title(f"workspace prior: {w.effective_parameters:.1f} effective of {len(w.names)} parameters")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="center right")
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return _png(fig)


def _rms_table(pair, paper_key: str | None, heads: tuple[str, str]) -> list[str]:
    paper = PAPER_RMS.get(paper_key) if paper_key else None
    cols = list(heads) + ([f"paper {heads[0]}", f"paper {heads[1]}"] if paper else [])
    lines = ["| | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for label, cells in rms_rows(pair, paper):
        unit = "mm" if "mm" in label else "rad"
        name = "RMS translation" if unit == "mm" else "RMS orientation"
        lines.append(f"| {name} ({unit}) | " + " | ".join(cells) + " |")
    return lines


def _header(result: CalibrationResult, extra: str) -> list[str]:
    robot = result.model.robot
    n_id = result.identification[1].poses
    lines = [f"# Calibration report: {robot.name}, preset {result.parameters.name}", ""]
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
    lines = ["", f"## Table 3 - identification poses ({result.identification[1].poses})", ""]
    lines += _rms_table(result.identification, "identification" if paper else None, ("initial", "final"))
    if result.verification is not None:
        lines += ["", f"## Table 5 - verification poses ({result.verification[1].poses})", ""]
        lines += _rms_table(result.verification, "verification" if paper else None, ("nominal", "calibrated"))
    return lines


def _parameter_section(result: CalibrationResult, paper: bool) -> list[str]:
    lines = [
        "",
        "## Table 4 - parameters",
        "",
        "Change is nominal - updated, as in the paper. Std: one standard deviation "
        "(identifiable parameters not at a bound).",
        "",
    ]
    head = "| parameter | unit | nominal | updated | change | std | flags |" + (" paper updated |" if paper else "")
    lines += [head, "|---|---|---:|---:|---:|---:|---|" + ("---:|" if paper else "")]
    for i, p in enumerate(result.parameters):
        if not p.free:
            continue
        k, unit = (MM, "mm") if p.unit == "m" else (1.0, "rad")
        std = result.std.get(p.name)
        row = (
            f"| {p.name} | {unit} | {result.nominal[i] * k:.3f} | {result.values[i] * k:.3f} | "
            f"{(result.nominal[i] - result.values[i]) * k:.3f} | "
            f"{'-' if std is None else f'{std * k:.3g}'} | {flags(result, p.name)} |"
        )
        if paper:
            row += f" {PAPER_UPDATED[p.name] * k:.3f} |" if p.name in PAPER_UPDATED else " |"
        lines.append(row)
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
    for g in ident.groups:
        members = ", ".join(f"`{n}`" for n in g)
        if g[0] in result.released:
            lines.append(
                f"- released `{g[0]}` (fixing it made a partner hit a bound); dependent group: {members}, "
                "solved by minimum-norm steps within the bounds"
            )
        else:
            lines.append(f"- fixed `{g[0]}` (not identifiable); dependent group: {members}")
    if result.at_bound:
        lines.append(f"- ended at a bound (bound-limited estimates): {', '.join(f'`{n}`' for n in result.at_bound)}")
    for a, b, c in result.uncertainty.high_pairs:
        lines.append(f"- high correlation `{a}` ~ `{b}`: {c:+.3f}")
    return lines


PLOT_TITLES = {
    "errors": "Error per pose",
    "histograms": "Error histograms",
    "parameters": "Parameter changes (+-2 sigma)",
    "spectrum": "Singular-value spectrum",
    "excitation": "Workspace prior: excitation and shrinkage",
}


def report_markdown(result: CalibrationResult, images: dict[str, str], paper: bool, extra: str = "") -> str:
    """The report as Markdown; ``images`` maps plot keys to file names."""
    lines = _header(result, extra) + _rms_sections(result, paper) + _parameter_section(result, paper)
    lines += _identifiability_section(result)
    if result.workspace_prior is not None:
        lines += ["", "## Regularisation", "", f"- {result.workspace_prior.summary()}."]
    if result.warnings:
        lines += ["", "## Warnings", ""] + [f"- {w}" for w in result.warnings]
    lines += ["", "## Plots", ""]
    for key, title in PLOT_TITLES.items():
        if key in images:
            lines += [f"### {title}", "", f"![{title}]({images[key]})", ""]
    return "\n".join(lines) + "\n"


def _md_to_html(md: str, images: dict[str, bytes], names: dict[str, str]) -> str:
    """A small Markdown subset (headings, tables, lists, images, paragraphs) to HTML."""
    out = []
    lines = md.splitlines()
    i = 0
    inline = {names[k]: base64.b64encode(v).decode() for k, v in images.items()}

    def fmt(text: str) -> str:
        import re

        t = html.escape(text)
        return re.sub(r"`([^`]+)`", r"<code>\1</code>", t)

    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{fmt(line[level:].strip())}</h{level}>")
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append([c.strip() for c in lines[i].strip("|").split("|")])
                i += 1
            out.append("<table><tr>" + "".join(f"<th>{fmt(c)}</th>" for c in rows[0]) + "</tr>")
            for r in rows[2:]:
                out.append("<tr>" + "".join(f"<td>{fmt(c)}</td>" for c in r) + "</tr>")
            out.append("</table>")
            continue
        elif line.startswith("- "):
            out.append("<ul>")
            while i < len(lines) and lines[i].startswith("- "):
                out.append(f"<li>{fmt(lines[i][2:])}</li>")
                i += 1
            out.append("</ul>")
            continue
        elif line.startswith("!["):
            alt, src = line[2:].split("](")
            src = src.rstrip(")")
            out.append(f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{inline[src]}">')
        elif line.strip():
            out.append(f"<p>{fmt(line)}</p>")
        i += 1
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px}"
        "td{text-align:right}td:first-child{text-align:left}img{max-width:100%}code{background:#f3f3f3}"
    )
    return (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>pincal report</title>"
        f"<style>{style}</style></head><body>" + "\n".join(out) + "</body></html>\n"
    )


#: The files a report folder holds (relative paths), the excitation plot only with a workspace prior.
REPORT_FILES = ("report.md", "report.html", *(f"plots/{k}.png" for k in PLOT_TITLES))


def render_report(
    result: CalibrationResult, paper: bool = False, extra: str = "", plots: str = "plots"
) -> dict[str, bytes]:
    """The report's files: ``report.md``, ``report.html`` (self-contained) and the plot PNGs.

    Returns:
        Relative path -> content, to be written into the report folder.
    """
    images = {
        "errors": plot_errors(result),
        "histograms": plot_histograms(result),
        "parameters": plot_parameters(result),
        "spectrum": plot_spectrum(result),
    }
    if result.workspace_prior is not None:
        images["excitation"] = plot_excitation(result)
    names = {k: f"{plots}/{k}.png" for k in images}
    files = {names[k]: data for k, data in images.items()}
    md = report_markdown(result, names, paper, extra)
    files["report.md"] = md.encode("utf-8")
    files["report.html"] = _md_to_html(md, images, names).encode("utf-8")
    return files


def write_report(
    result: CalibrationResult, folder: str | Path, paper: bool = False, extra: str = "", plots: str = "plots"
) -> dict[str, Path]:
    """Write the report (:func:`render_report`) into ``folder``, each file atomically.

    Returns:
        Plot key (``errors``, ...), ``markdown`` and ``html`` -> the path written.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for rel, data in render_report(result, paper, extra, plots).items():
        write_bytes(folder / rel, data)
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
