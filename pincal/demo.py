"""``pincal demo``: the paper's experiment end to end on the virtual testbed, and why its numbers are what they are.

1. simulate the raw logs (encoders, tracker) of the identification, verification and
   base-frame runs (:mod:`pincal.simulation.testbed`);
2. prepare the pose sets (joint-level calibration, synchronisation, static windows);
3. find the nominal base frame A_0,F200 from the seven Table 2 poses (eq. (12));
4. identify the paper's 20 parameters on the identification poses, with the paper's bounds
   (the paper's protocol);
5. identify them again on the same poses with the base frame registered from the data
   (``--base auto``): the paper's protocol is bound-limited (the Table 2 base is off by more
   than the bounds let the identification absorb), the registered start is not;
6. verify both on the verification poses; the console and the report show them side by side
   with the paper's values, and say which parameters hit their bounds;
7. write the report (first in the output folder), the result JSON (the paper's protocol), the
   parameters CSV, the calibrated URDF (with its meshes) and its delta, and the viewer page.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pincal.calibration.base_frame import BaseFrameEstimate, estimate_base_frame
from pincal.calibration.identify import calibrate
from pincal.calibration.pipeline import Calibration, Setup, build_model
from pincal.calibration.result_file import file_inputs, pincal_version, result_json
from pincal.calibration.results import CalibrationResult
from pincal.io.transaction import write_file
from pincal.kinds.pose_set import write_pose_set
from pincal.measurement.config import load_config
from pincal.measurement.encoders import read_encoder_csv
from pincal.measurement.sync import Prepared, prepare
from pincal.measurement.tracker import read_tracker_csv
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_RMS
from pincal.model.parameters import BASE_NAMES, base_values
from pincal.model.presets import paper_preset
from pincal.model.robot import Robot, load_linkage, robot_data_dir
from pincal.outputs.delta import delta_yaml
from pincal.outputs.report import parameters_csv, write_report
from pincal.outputs.tables import all_tables
from pincal.outputs.urdf import calibrated_urdf
from pincal.simulation.testbed import RUNS, simulate

log = logging.getLogger("pincal")


class _Steps:
    """Progress lines: ``[k/n] what ... done (t s)``."""

    def __init__(self, n: int):
        self.n, self.k = n, 0

    def __call__(self, what: str):
        self.k += 1
        return _Step(f"[{self.k}/{self.n}] {what}")


class _Step:
    def __init__(self, text: str):
        self.text = text

    def __enter__(self) -> _Step:
        self.t0 = time.perf_counter()
        log.info("%s ...", self.text)
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            log.info("      done (%.1f s)", time.perf_counter() - self.t0)


def _prepare_runs(out: Path, robot: Robot, truth: dict) -> dict[str, Prepared]:
    """Pose sets of every simulated run, written to ``out/poses/``."""
    raw = out / "raw"
    config = load_config(raw / "config.toml")
    prepared = {}
    (out / "poses").mkdir(exist_ok=True)
    for run in RUNS:
        enc = read_encoder_csv(raw / run / "encoders.csv", robot.joint_names)
        p = prepare(enc, read_tracker_csv(raw / run / "tracker.csv"), config, robot.joint_names, robot=robot)
        write_pose_set(out / "poses" / f"{run}.csv", p.poses)
        kept = sum(w.kept for w in p.windows)
        log.info(
            "    %s: lag %.3f s (true %.3f), %d of %d windows kept",
            run,
            p.lag,
            truth["runs"][run]["lag_s"],
            kept,
            len(p.windows),
        )
        prepared[run] = p
    return prepared


@dataclass(frozen=True, eq=False)
class Protocols:
    """The paper's protocol and the same poses with the base registered from the data.

    Attributes:
        paper: Calibration from the Table 2 base frame (the paper's protocol).
        registered: Calibration from the base registered onto the identification poses.
        base: The Table 2 base-frame estimate (its fit residual).
        registered_base: The registered nominal base ``X .. Rz`` [m, rad].
        truth_gap: RMS distance between the calibrated and the true platform positions on the
            verification poses, per protocol (``paper``, ``registered``) [m].
    """

    paper: CalibrationResult
    registered: CalibrationResult
    base: BaseFrameEstimate
    registered_base: dict[str, float]
    truth_gap: dict[str, float]

    def _cells(self, key: str, rotation: bool) -> list[str]:
        cells = []
        for res in (self.paper, self.registered):
            pair = res.identification if key == "identification" else res.verification
            assert pair is not None
            b, a = pair
            cells.append(
                f"{(b.rms_rotation or 0) * 1e3:.3f} -> {(a.rms_rotation or 0) * 1e3:.3f}"
                if rotation
                else f"{b.rms_translation * 1e3:.3f} -> {a.rms_translation * 1e3:.3f}"
            )
        paper = PAPER_RMS[key]
        k = 1 if rotation else 0
        cells.append(f"{paper['before'][k] * 1e3:.3f} -> {paper['after'][k] * 1e3:.3f}")
        return cells

    def rows(self) -> list[tuple[str, list[str]]]:
        """Rows (label, [paper's protocol, base registered, the paper]) of the comparison."""
        rows = []
        for key in ("identification", "verification"):
            rows.append((f"{key} RMS translation (mm)", self._cells(key, False)))
            rows.append((f"{key} RMS orientation (mrad)", self._cells(key, True)))
        bound = [", ".join(r.at_bound) or "none" for r in (self.paper, self.registered)]
        rows.append(("parameters at a bound", [*bound, "a2, d3p, a4 (by 10 mm)"]))
        gap = [f"{self.truth_gap[k] * 1e3:.3f}" for k in ("paper", "registered")]
        rows.append(("distance to the true robot, verification (mm)", [*gap, "-"]))
        return rows

    def explanation(self) -> str:
        """Why the paper's protocol is bound-limited, in numbers."""
        fit = base_values(self.base.fit)
        dt = np.linalg.norm([fit[n] - self.registered_base[n] for n in BASE_NAMES[:3]])
        dr = np.linalg.norm([fit[n] - self.registered_base[n] for n in BASE_NAMES[3:]])
        hit = ", ".join(self.paper.at_bound) or "no parameter"
        return (
            f"The paper's protocol starts from the base frame fitted to the {self.base.poses} Table 2 poses under "
            f"the nominal model. That fit leaves {self.base.rms_translation_m * 1e3:.2f} mm / "
            f"{self.base.rms_rotation_rad * 1e3:.1f} mrad RMS: the nominal model's errors go into the base, which "
            f"is {dt * 1e3:.1f} mm / {dr * 1e3:.1f} mrad away from the base registered onto the identification "
            "poses. The identification then has to absorb that offset within the paper's bounds (10 mm / 0.1 rad "
            f"on the linkage, 20 mm / 0.2 rad on the base): {hit} end on a bound, so the estimate is bound-limited "
            f"and verifies at {self.paper.verification[1].rms_translation * 1e3:.2f} mm. "  # type: ignore[index]
            "Registering the base from the data first (closed form, then least squares: `--base auto`) starts "
            "inside the bounds: "
            f"{', '.join(self.registered.at_bound) or 'no parameter'} at a bound, "
            f"{self.registered.verification[1].rms_translation * 1e3:.2f} mm on verification "  # type: ignore[index]
            "(the measurement noise floor)."
        )

    def console(self) -> str:
        """The comparison as console lines."""
        heads = ("paper's protocol", "base registered", "the paper")
        lines = ["Paper's protocol (base from Table 2) vs base registered from the data, same poses; before -> after"]
        lines.append(f"{'':47s}" + "".join(f"{h:>24s}" for h in heads))
        lines += [f"{label:47s}" + "".join(f"{c:>24s}" for c in cells) for label, cells in self.rows()]
        return "\n".join(lines) + "\n" + self.explanation()

    def markdown(self) -> str:
        """The comparison as a report section."""
        lines = ["## Why 3.8 mm and not 0.5 mm: the paper's protocol and a registered base", ""]
        lines += ["| | paper's protocol (base from Table 2) | base registered from the data | the paper |"]
        lines += ["|---|---:|---:|---:|"] + [f"| {label} | " + " | ".join(c) + " |" for label, c in self.rows()]
        return "\n".join([*lines, "", self.explanation()])


def _protocols(robot: Robot, prepared: dict[str, Prepared], truth: dict, base: BaseFrameEstimate) -> Protocols:
    ident, verify = prepared["identification"].poses, prepared["verification"].poses
    paper_model = CalibrationModel(robot, paper_preset(robot, base_values(base.fit)))
    paper = calibrate(paper_model, ident, verify)
    registered_model, _, nominal = build_model(robot, "paper", ident, base="auto")
    registered = calibrate(registered_model, ident, verify)
    gaps = {}
    for key, res in (("paper", paper), ("registered", registered)):
        true_vals = res.model.parameters.values(truth["parameters"])
        _, p_true = res.model.predict(true_vals, verify.q)
        _, p_cal = res.model.predict(res.values, verify.q)
        gaps[key] = float(np.sqrt(np.mean(np.sum((p_true - p_cal) ** 2, axis=1))))
    return Protocols(paper, registered, base, {n: nominal[n] for n in BASE_NAMES}, gaps)


def _write_results(out: Path, shown: Path, calibration: Calibration) -> None:
    """result.json (with its inputs as they will be named), parameters.csv, the URDF with its meshes, the delta."""
    inputs = file_inputs({run: out / "poses" / f"{run}.csv" for run in RUNS})
    for item in inputs:
        item["path"] = str((shown / Path(item["path"]).relative_to(out.resolve())).resolve())
    result = calibration.result
    write_file(out / "result.json", result_json(result, calibration=calibration, inputs=inputs))
    write_file(out / "parameters.csv", parameters_csv(result))
    exported = calibrated_urdf(result)
    write_file(out / "calibrated_linkage.urdf", exported.text)
    write_file(out / "calibrated_linkage_delta.yaml", delta_yaml(exported, "linkage", pincal_version()))
    meshes = robot_data_dir() / "meshes"
    (out / "meshes").mkdir(exist_ok=True)
    for mesh in sorted(meshes.glob("*.stl")):  # the URDF's relative mesh references resolve beside it
        write_file(out / "meshes" / mesh.name, mesh.read_bytes())


def run_demo(
    out: Path,
    seed: int = 2008,
    n_poses: int = 60,
    n_verify: int = 49,
    viewer: bool = True,
    shown_as: Path | None = None,
) -> int:
    """Run the demo into ``out``; prints the tables beside the paper's values.

    ``shown_as`` is the folder named in the messages when ``out`` is a staging folder that
    will be moved there.
    """
    t0 = time.perf_counter()
    steps = _Steps(7 if viewer else 6)
    out, shown = Path(out), Path(shown_as or out)
    with steps(f"simulating the experiment's raw logs (seed {seed}, {n_poses} + {n_verify} + 7 poses)"):
        truth = simulate(out / "raw", seed=seed, n_poses=n_poses, n_verify=n_verify)
    robot = load_linkage()
    with steps("preparing pose sets (joint-level calibration, sync, static windows)"):
        prepared = _prepare_runs(out, robot, truth)
    with steps("nominal base frame from the 7 Table 2 poses (eq. 12)"):
        base = estimate_base_frame(CalibrationModel(robot, paper_preset(robot)), prepared["base"].poses)
    with steps("identifying the paper's 20 parameters (bounded LM), then again with the base registered"):
        protocols = _protocols(robot, prepared, truth, base)
    result = protocols.paper
    print(base.summary(), all_tables(result, paper=True), protocols.console(), sep="\n\n")
    setup = Setup("linkage", robot.frame, (), "paper", False, result.model.length, "given", base_values(base.fit))
    ident, verify = prepared["identification"].poses, prepared["verification"].poses
    calibration = Calibration(setup, result.model, result, (ident,), (verify,))
    with steps("writing the result JSON, parameters CSV, calibrated URDF and its delta"):
        _write_results(out, shown, calibration)
    extra = _data_note(seed, truth, prepared, base) + "\n\n" + protocols.markdown()
    with steps("writing the report (report.html, report.md, plots/)"):
        document = json.loads((out / "result.json").read_text())
        page = "viewer.html" if viewer else None
        write_report(result, out, paper=True, extra=extra, document=document, viewer=page, calibration=calibration)
    if viewer:
        from pincal.outputs.viewer import ViewerScene
        from pincal.outputs.viewer_page import write_viewer_page

        with steps("writing the viewer page (viewer.html, offline)"):
            sets = {run: prepared[run].poses for run in ("identification", "verification")}
            scene = ViewerScene.from_model(result.model, result.nominal, result.values, sets)
            write_viewer_page(out / "viewer.html", scene)
    print(contents_line(out, shown, time.perf_counter() - t0))
    return 0


def contents_line(out: Path, shown: Path, seconds: float) -> str:
    """The demo's last line: the report first, then every other entry of the folder ``out`` (shown as ``shown``)."""
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in Path(out).iterdir() if not p.name.startswith("."))
    rest = ", ".join(n for n in names if n != "report.html")
    return f"\nopen {Path(shown) / 'report.html'} first; also in {shown}/: {rest} ({seconds:.1f} s)"


def _data_note(seed: int, truth: dict, prepared: dict[str, Prepared], base: BaseFrameEstimate) -> str:
    true_lags = ", ".join(f"{truth['runs'][r]['lag_s']:.3f}" for r in RUNS)
    est_lags = ", ".join(f"{prepared[r].lag:.3f}" for r in RUNS)
    v = base_values(base.fit)
    return (
        "Data: the virtual testbed (`pincal simulate`, seed "
        f"{seed}): true robot = Table 4 Updated values, 0.35 mm marker noise, encoder quantisation, "
        f"clock lags {true_lags} s (estimated {est_lags} s). Nominal base frame from the 7 "
        f"Table 2 poses: X {v['X'] * 1e3:.3f} Y {v['Y'] * 1e3:.3f} Z {v['Z'] * 1e3:.3f} mm, "
        f"Rx {v['Rx'] * 1e3:.2f} Ry {v['Ry'] * 1e3:.2f} Rz {v['Rz'] * 1e3:.2f} mrad."
    )
