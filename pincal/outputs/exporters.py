"""Every output format of a calibration, registered in one place.

An :class:`Exporter` is a command-line option (``--json OUT.json``), what it writes (a file or a
folder of files) and the function that renders a calibration into bytes. ``pincal calibrate``
adds one option per exporter, plans every target before any work, renders them all and writes
them in one transaction (:class:`pincal.io.transaction.Outputs`): a new output format is one more
entry of :data:`EXPORTERS` (and its function), nothing else.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pincal.calibration.pipeline import Calibration

log = logging.getLogger("pincal")


@dataclass(frozen=True)
class Context:
    """What the exporters share: the calibration, its inputs, the paper's tables or not.

    Attributes:
        run: The pipeline run.
        inputs: ``[{role, path, sha256}]`` of the files read (the result JSON's provenance).
        paper: Whether the run is the paper's protocol (its tables' numbering).
    """

    run: Calibration
    inputs: list[dict]
    paper: bool = False

    def created(self) -> str:
        """The time stamp of every document of this context (ISO 8601 UTC, fixed at the first call)."""
        cached = self.__dict__.get("_created")
        if cached is None:
            import datetime

            cached = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
            object.__setattr__(self, "_created", cached)
        return cached

    def document(self) -> str:
        """The result JSON with the residuals inline (made once per context)."""
        cached = self.__dict__.get("_document")
        if cached is None:
            from pincal.calibration.result_file import result_json

            cached = result_json(self.run.result, calibration=self.run, inputs=self.inputs, created=self.created())
            object.__setattr__(self, "_document", cached)
        return cached

    def provenance(self) -> dict:
        """The result JSON's fields without the per-pose residuals (what the report shows of it)."""
        from pincal.calibration.result_file import result_to_dict

        return result_to_dict(
            self.run.result, calibration=self.run, inputs=self.inputs, created=self.created(), per_pose={}
        )


@dataclass(frozen=True)
class Exporter:
    """One output format.

    Attributes:
        name: The option's name (``json`` for ``--json``).
        metavar: What the option takes (``OUT.json``, ``DIR``).
        help: What it writes, for ``--help``.
        folder: Whether the target is a folder (of :attr:`files`) rather than a file.
        files: The files written into a folder target (checked before any work).
        render: ``(context, target) -> {relative path: bytes}`` ('' for a file target itself;
            for a file target, another name is a file beside it, one of :attr:`siblings`).
        siblings: ``target -> paths`` beside a file target that ``render`` may write (planned
            and checked with the target, before any work).
    """

    name: str
    metavar: str
    help: str
    render: Callable[[Context, Path], Mapping[str, bytes]]
    folder: bool = False
    files: tuple[str, ...] = ()
    siblings: Callable[[Path], tuple[Path, ...]] = lambda target: ()  # noqa: ARG005 -- none by default


def _json(ctx: Context, target: Path) -> Mapping[str, bytes]:
    from pincal.calibration.result_file import result_files

    files = result_files(ctx.run, target, ctx.inputs, created=ctx.created())
    return {("" if path == target else path.name): data for path, data in files.items()}


def _json_siblings(target: Path) -> tuple[Path, ...]:
    """The residuals side file of a large calibration (none for standard output)."""
    from pincal.calibration.result_file import residuals_path
    from pincal.io.transaction import regular_output

    return (residuals_path(target),) if regular_output(target) else ()


def _csv(ctx: Context, target: Path) -> Mapping[str, bytes]:  # noqa: ARG001 -- the exporters' signature
    from pincal.outputs.report import parameters_csv

    return {"": parameters_csv(ctx.run.result).encode("utf-8")}


def _urdf(ctx: Context, target: Path) -> Mapping[str, bytes]:
    from pincal.outputs.urdf import calibrated_urdf, note_compliances, note_meshes

    exported = calibrated_urdf(ctx.run.result)
    note_meshes(exported, target)
    note_compliances(ctx.run.result, f"the URDF {target}")
    return {"": exported.text.encode("utf-8")}


def _delta(ctx: Context, target: Path) -> Mapping[str, bytes]:
    from pincal.calibration.result_file import pincal_version
    from pincal.outputs.delta import delta_yaml
    from pincal.outputs.urdf import calibrated_urdf, note_compliances

    note_compliances(ctx.run.result, f"the delta {target}")
    return {"": delta_yaml(calibrated_urdf(ctx.run.result), ctx.run.setup.robot, pincal_version()).encode("utf-8")}


def _report(ctx: Context, target: Path) -> Mapping[str, bytes]:  # noqa: ARG001 -- the exporters' signature
    from pincal.outputs.report import render_report

    run = ctx.run
    return render_report(run.result, paper=ctx.paper, document=ctx.provenance(), choice=run.choice, calibration=run)


def _viewer(ctx: Context, target: Path) -> Mapping[str, bytes]:  # noqa: ARG001 -- the exporters' signature
    from pincal.kinds.pose_set import PoseSet
    from pincal.outputs.viewer import ViewerScene
    from pincal.outputs.viewer_page import viewer_html

    run = ctx.run
    sets: dict[str, Any] = {}
    for role, data in (("identification", run.measurements), ("verification", run.verification)):
        poses = [m for m in data if isinstance(m, PoseSet)]
        for i, m in enumerate(poses):
            sets[role if len(poses) == 1 else f"{role} {i + 1}"] = m
    scene = ViewerScene.from_model(run.model, run.result.nominal, run.result.values, sets)
    return {"": viewer_html(scene).encode("utf-8")}


def _report_files() -> tuple[str, ...]:
    from pincal.outputs.report import REPORT_FILES

    return REPORT_FILES


#: Every output format of ``pincal calibrate``, in the order of ``--help``.
EXPORTERS: tuple[Exporter, ...] = (
    Exporter(
        "json",
        "OUT.json",
        "the result JSON ('-': standard output; above 20,000 poses the per-pose residuals go into "
        "OUT.residuals.npz beside it)",
        _json,
        siblings=_json_siblings,
    ),
    Exporter(
        "urdf",
        "OUT.urdf",
        "the calibrated URDF (the source kept as it was; the measured frame pincal_tool, the "
        "measurement frame pincal_reference)",
        _urdf,
    ),
    Exporter("delta", "OUT.yaml", "the calibration as a YAML delta on the source (docs/ros.md)", _delta),
    Exporter("csv", "OUT.csv", "the parameters as CSV", _csv),
    Exporter("report", "DIR", "report.md, report.html and plots/ in this folder", _report, folder=True),
    Exporter("viewer", "OUT.html", "the offline before/after viewer page of the pose sets", _viewer),
)


def exporter(name: str) -> Exporter:
    """The exporter ``name``."""
    return next(e for e in EXPORTERS if e.name == name)


def report_files() -> tuple[str, ...]:
    """The files the report writes into its folder."""
    return _report_files()
