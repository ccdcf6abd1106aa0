"""The report's plots, drawn with matplotlib without pyplot.

Errors per pose, histograms, parameter changes, correlations, singular values and the
workspace prior's excitation.

Units as in the tables: mm and mrad; one sign convention, change = updated - nominal.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING

import numpy as np

from pincal.calibration.results import CalibrationResult
from pincal.kinds.errors import ErrorStats
from pincal.outputs.tables import scale

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

MM = 1e3
MRAD = 1e3
NOMINAL, CALIBRATED = "tab:red", "tab:blue"


def _figure(figsize: tuple[float, float]) -> Figure:
    """A figure on its own Agg canvas: no pyplot, no global backend (a notebook keeps its own)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def _integer_ticks(ax: Axes, axis: str = "x") -> None:
    from matplotlib.ticker import MaxNLocator

    (ax.xaxis if axis == "x" else ax.yaxis).set_major_locator(MaxNLocator(integer=True))


def _sets(result: CalibrationResult) -> list[tuple[str, tuple[ErrorStats, ErrorStats]]]:
    sets = [("identification", result.identification)]
    if result.verification is not None:
        sets.append(("verification", result.verification))
    return sets


def _rows(result: CalibrationResult) -> list[tuple[str, str, float]]:
    """(attribute, label, scale) of the error rows: translation always, rotation for full poses."""
    rows = [("translation", "translation error [mm]", MM)]
    if result.identification[0].rotation is not None:
        rows.append(("rotation", "rotation error [mrad]", MRAD))
    return rows


def plot_errors(result: CalibrationResult) -> bytes:
    """Translation and rotation error per pose, nominal and calibrated, poses sorted by the calibrated error."""
    sets, rows = _sets(result), _rows(result)
    fig = _figure((5.5 * len(sets), 2.9 * len(rows)))
    axes = fig.subplots(len(rows), len(sets), squeeze=False)
    for c, (name, (before, after)) in enumerate(sets):
        x = np.arange(1, before.poses + 1)
        for r, (attr, label, k) in enumerate(rows):
            ax = axes[r, c]
            order = np.argsort(-getattr(after, attr), kind="stable")
            ax.plot(x, getattr(before, attr)[order] * k, "o", ms=3, label="nominal", color=NOMINAL, alpha=0.6)
            ax.plot(x, getattr(after, attr)[order] * k, "o-", ms=3, label="calibrated", color=CALIBRATED)
            ax.set_title(f"{name} ({before.poses} poses)", fontsize=10)
            ax.set_xlabel("pose rank (worst calibrated error first)")
            ax.set_ylabel(label)
            ax.set_ylim(bottom=0)
            _integer_ticks(ax)
            ax.grid(alpha=0.3)
            if r == 0 and c == 0:
                ax.legend(fontsize=8)
    return _png(fig)


def plot_histograms(result: CalibrationResult) -> bytes:
    """Histograms of the translation and rotation errors, calibrated over nominal (translucent)."""
    sets, rows = _sets(result), _rows(result)
    fig = _figure((5 * len(sets), 2.9 * len(rows)))
    axes = fig.subplots(len(rows), len(sets), squeeze=False)
    for c, (name, pair) in enumerate(sets):
        for r, (attr, label, k) in enumerate(rows):
            ax = axes[r, c]
            before, after = (getattr(e, attr) * k for e in pair)
            bins = np.linspace(0, max(before.max(), after.max()) or 1.0, 25)
            ax.hist(before, bins=bins, alpha=0.4, color=NOMINAL, label="nominal")
            ax.hist(after, bins=bins, alpha=0.8, color=CALIBRATED, label="calibrated")
            ax.set_title(f"{name} ({pair[0].poses} poses)", fontsize=10)
            ax.set_xlabel(label)
            ax.set_ylabel("poses")
            _integer_ticks(ax, "y")
            if r == 0 and c == 0:
                ax.legend(fontsize=8)
    return _png(fig)


#: The parameter panels: SI unit -> title (shown in :func:`pincal.outputs.tables.scale`'s units).
PANELS = {"m": "lengths", "rad": "angles", "rad/Nm": "joint compliances", "m/N": "prismatic joint compliances"}


def plot_parameters(result: CalibrationResult) -> bytes:
    """Change (updated - nominal) of each free parameter with +-2 sigma bars, mm and mrad panels."""
    from matplotlib.ticker import MaxNLocator

    ps = result.parameters
    groups: dict[str, list[int]] = {unit: [] for unit in PANELS}
    for i, p in enumerate(ps):
        if p.free:
            groups.setdefault(p.unit, []).append(i)
    panels = [(u, idx) for u, idx in groups.items() if idx]
    tall = max((len(i) for _, i in panels), default=1)
    fig = _figure((5.5 * max(len(panels), 1), 0.28 * tall + 1.8))
    axes = fig.subplots(1, max(len(panels), 1), squeeze=False)
    for c, (unit, idx) in enumerate(panels):
        ax = axes[0, c]
        names = [ps.parameters[i].name for i in idx]
        k, shown = scale(unit)
        change = (result.values[idx] - result.nominal[idx]) * k
        std = np.array([result.std.get(n, np.nan) for n in names]) * k
        y = np.arange(len(idx))
        colors = [
            "tab:orange" if n in result.at_bound else "tab:gray" if n not in result.std else "tab:blue" for n in names
        ]
        ax.barh(y, change, color=colors, alpha=0.7)
        ok = np.isfinite(std)
        ax.errorbar(change[ok], y[ok], xerr=2 * std[ok], fmt="none", ecolor="black", capsize=3)
        ax.set_yticks(y, names, fontsize=8 if len(idx) < 40 else 6)
        ax.invert_yaxis()
        ax.axvline(0, color="black", lw=0.8)
        ax.set_xlabel(f"change = updated - nominal [{shown}]")
        ax.set_title(PANELS.get(unit, unit), fontsize=10)
        ax.xaxis.set_major_locator(MaxNLocator(nbins=5))  # (narrow panels: labels that do not overlap)
        ax.grid(alpha=0.3, axis="x")
    fig.suptitle("bars: +-2 sigma; orange: at a bound; grey: no std (fixed, dependent or released)", fontsize=9)
    return _png(fig)


def plot_correlation(result: CalibrationResult) -> bytes:
    """Heat map of the correlations of the parameters that have a standard deviation."""
    unc = result.uncertainty
    n = len(unc.names)
    size = min(max(4.0, 0.22 * n + 2.5), 16.0)
    fig = _figure((size + 1.2, size))
    ax = fig.subplots()
    if n == 0:
        ax.text(0.5, 0.5, "no parameter has a standard deviation", ha="center", va="center")
        ax.set_axis_off()
        return _png(fig)
    image = ax.imshow(np.asarray(unc.correlation), vmin=-1, vmax=1, cmap="RdBu_r")
    font = 8 if n <= 30 else 6 if n <= 60 else 4
    ax.set_xticks(np.arange(n), unc.names, rotation=90, fontsize=font)
    ax.set_yticks(np.arange(n), unc.names, fontsize=font)
    ax.set_title(f"correlations of the {n} parameters with a std (|corr| > 0.9 listed in the text)", fontsize=10)
    fig.colorbar(image, ax=ax, shrink=0.8, label="correlation [-]")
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
        ax.legend(fontsize=8)
    ax.set_title(f"rank {ident.rank} of {s.size}, condition number {ident.condition_number:.3g}", fontsize=10)
    ax.set_xlabel("singular value index")
    ax.set_ylabel("singular value [m] (scaled columns)")
    _integer_ticks(ax)
    ax.grid(alpha=0.3, which="both")
    return _png(fig)


def plot_excitation(result: CalibrationResult) -> bytes:
    """Workspace prior: excitation ratio and shrink factor of each direction."""
    w = result.workspace_prior
    if w is None:
        raise ValueError("no workspace prior in this result")
    fig = _figure((6, 3.2))
    ax = fig.subplots()
    x = np.arange(1, w.excitation.size + 1)
    ax.semilogy(x, np.maximum(w.excitation, 1e-6), "o-", label="excitation ratio")
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set_xlabel("direction (weakest first)")
    ax.set_ylabel("workspace / identification [-]")
    _integer_ticks(ax)
    ax2 = ax.twinx()
    ax2.plot(x, w.shrink, "s--", color="tab:orange", label="shrink factor")
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_ylabel("shrink factor [-]")
    ax.set_title(f"{w.effective_parameters:.1f} effective of {len(w.names)} parameters", fontsize=10)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="center right", fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return _png(fig)
