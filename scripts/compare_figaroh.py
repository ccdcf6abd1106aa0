"""Side-by-side benchmark: pincal and FIGAROH on the same calibration problems, in one run.

Problems (position-only, point 1 of the hand body / the tool point):

* the TIAGo motion-capture data of FIGAROH's examples (``../shared/data/tiago``): training
  2021-11-30 (37 postures), validation 2021-11-26 (62 postures), with each model class:
  ``registration`` (base frame 6-D + tool point 3-D), ``offsets`` (+ joint offsets) and
  ``placements`` (+ full 6-D joint placement errors, reduced to identifiable parameters) and
  ``placements + workspace prior`` (pincal's empirical-Bayes regularisation,
  ``--regularize workspace``; FIGAROH's column is its plain ``full_params`` fit again);
* a simulated ur5 (example-robot-data): a true robot with joint offsets and small placement
  errors, 0.1 mm point noise, 60 training and 60 validation configurations.

For each: RMS of the point-1 position error (training, validation) [mm] and the median wall time
of the whole fit, data already in memory for both; the two toolboxes run interleaved, pair by
pair, and the speed-up is the median of the per-pair ratios (timing all of one side and then
all of the other inflates the ratio when the machine's speed drifts): pincal's preset +
register + calibrate, FIGAROH's initialize (reads its CSV, selects identifiable parameters) +
solve; FIGAROH's constructor (YAML parsing) and both sides' validation errors are not timed.
FIGAROH is a benchmark-only dependency (``pip install figaroh``); without it only pincal's side
is printed. FIGAROH loads URDF meshes; the URDFs are copied without their
visual and collision elements into a temporary folder for it (kinematics are unchanged).

With ``--processes`` the TIAGo problems run as whole processes instead, each started afresh and
timed from outside (wall clock and CPU time around the child, ``os.wait4``), pincal's
``pincal -q calibrate train.csv --robot tiago_48_schunk.urdf --frame arm_7_link --preset ...``
against a Python process that imports FIGAROH, parses its YAML and runs initialize + solve;
interleaved pair by pair after one warm-up pair, medians and the median of the per-pair ratios.

Usage::

    python scripts/compare_figaroh.py [--repeats 5] [--seed 0] [--data ../shared/data/tiago] [--processes]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import os
import platform
import re
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from pincal.calibration.identify import errors
from pincal.calibration.pipeline import robot_for_joints, run_calibration
from pincal.estimation.options import WorkspaceOptions
from pincal.kinds.pose_set import PoseSet, simulate_pose_set
from pincal.measurement.mocap import read_mocap_csv, to_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.model.robot import Robot, example_robot_urdf, load_robot, load_urdf
from pincal.simulation.synthetic import sample_configurations

ROOT = Path(__file__).resolve().parents[1]
TIAGO_JOINTS = ["torso_lift_joint"] + [f"arm_{i}_joint" for i in range(1, 8)]
CLASSES = ("registration", "offsets", "placements", "placements + workspace prior")
FIGAROH_LEVEL = {
    "registration": "joint_offset",
    "offsets": "joint_offset",
    "placements": "full_params",
    "placements + workspace prior": "full_params",  # pincal's regularised fit vs FIGAROH's same model class
}


# -- pincal ----------------------------------------------------------------------------------


def pincal_fit(robot: Robot, model_class: str, train: PoseSet, valid: PoseSet):  # type: ignore[no-untyped-def]
    """A callable timing the fit (preset, registration, calibration); it returns ``(seconds, (train, valid))``.

    The RMS point errors [m] on the training and the validation poses are computed after the
    timing, as FIGAROH's validation is.
    """
    preset, _, extra = model_class.partition(" + ")

    def run():  # type: ignore[no-untyped-def]
        workspace = WorkspaceOptions() if extra == "workspace prior" else None
        t0 = time.perf_counter()
        fit = run_calibration(train, robot=robot, preset=preset, workspace=workspace)
        seconds = time.perf_counter() - t0
        res = fit.result
        return seconds, (res.identification[1].rms_translation, errors(fit.model, res.values, valid).rms_translation)

    return run


# -- FIGAROH ---------------------------------------------------------------------------------


def _strip_meshes(urdf: Path, folder: Path) -> Path:
    text = urdf.read_text()
    text = re.sub(r"<visual\b.*?</visual>|<collision\b.*?</collision>", "", text, flags=re.S)
    out = folder / (urdf.stem + "_kinematics.urdf")
    out.write_text(text)
    return out


def _figaroh_config(folder: Path, joints: list[str], tool_frame: str, train: Path, valid: Path) -> Path:
    lines = [
        "_metadata:",
        '  schema_version: "2.0"',
        '  config_type: "robot_configuration"',
        "robot:",
        '  name: "bench"',
        "  properties:",
        "    joints:",
        f"      active_joints: [{', '.join(repr(j) for j in joints)}]",
        "tasks:",
        "  calibration:",
        "    enabled: true",
        "    parameters:",
        '      calibration_level: "joint_offset"',
        "      include_non_geometric: false",
        "    kinematics:",
        '      base_frame: "universe"',
        f'      tool_frame: "{tool_frame}"',
        "    measurements:",
        "      markers:",
        '        - name: "point"',
        f'          reference_joint: "{joints[-1]}"',
        "          measurable_dof: [true, true, true, false, false, false]",
        "      poses:",
        "        base_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
        "        tool_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
        "    data:",
        f'      source_file: "{train}"',
        f'      validation_data_file: "{valid}"',
    ]
    path = folder / "figaroh_config.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def figaroh_fit(urdf: Path, config: Path, model_class: str):  # type: ignore[no-untyped-def]
    """FIGAROH's fit of one model class; returns a callable timing initialize + solve."""
    from figaroh.calibration.base_calibration import BaseCalibration
    from figaroh.calibration.calibration_tools import calc_updated_fkm, drop_calibration_parameters
    from figaroh.tools.robot import load_robot as fig_load_robot

    class PointCalibration(BaseCalibration):
        def cost_function(self, var):  # type: ignore[no-untyped-def]
            return self.PEE_measured - calc_updated_fkm(self.model, self.data, var, self.q_measured, self.calib_config)

    with contextlib.redirect_stdout(io.StringIO()):
        robot = fig_load_robot(str(urdf), load_by_urdf=True)

    def run():  # type: ignore[no-untyped-def]
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            calib = PointCalibration(robot, str(config))  # parses the YAML: not timed
            calib.calib_config["calib_model"] = FIGAROH_LEVEL[model_class]
            calib.calib_config["known_baseframe"] = False
            calib.calib_config["known_tipframe"] = False
            t0 = time.perf_counter()
            calib.initialize()
            if model_class == "registration":
                joints = [n for n in calib.calib_config["param_name"] if not (n.startswith("base_") or "EE" in n)]
                drop_calibration_parameters(calib.calib_config, joints)
            calib.solve(plotting=False, enable_logging=False, html_report=False)
            seconds = time.perf_counter() - t0
            val = calib._compute_validation_metrics()
        err = np.stack([np.asarray(v) for v in val["error_fitted_per_dof"].values()], axis=1) * 1e-3
        return seconds, (float(calib.evaluation_metrics["rmse"]), float(np.sqrt(np.mean(np.sum(err**2, axis=1)))))

    return run


def _write_point_csv(path: Path, poses: PoseSet) -> None:
    with path.open("w") as fh:
        fh.write(",".join(["x1", "y1", "z1", *poses.joint_names]) + "\n")
        for p, q in zip(poses.position, poses.q, strict=True):
            fh.write(",".join(repr(float(v)) for v in (*p, *q)) + "\n")


# -- problems --------------------------------------------------------------------------------


def tiago_problem(data: Path) -> tuple[Robot, PoseSet, PoseSet, Path, Path, Path]:
    """Robot (joints absent from the data locked), training and validation point sets."""
    robot = load_urdf(data / "tiago_48_schunk.urdf", frame="arm_7_link", name="tiago")
    robot = robot_for_joints(robot, tuple(TIAGO_JOINTS))
    train_csv = data / "qualisys_2021-11-30_static_postures.csv"
    valid_csv = data / "qualisys_2021-11-26_static_postures.csv"
    # every posture alike: FIGAROH's weighting (pincal's default reads the export's marker_std_mm)
    train = to_pose_set(read_mocap_csv(train_csv)).reordered(robot.joint_names).with_covariance(None)
    valid = to_pose_set(read_mocap_csv(valid_csv)).reordered(robot.joint_names)
    return robot, train, valid, data / "tiago_48_schunk.urdf", train_csv, valid_csv


def ur5_problem(seed: int, folder: Path) -> tuple[Robot, PoseSet, PoseSet, Path, Path, Path]:
    """Simulated ur5: offsets and small placement errors, 0.1 mm noise."""
    robot = load_robot("ur5")
    rng = np.random.default_rng(seed)
    model = CalibrationModel(robot, make_preset("placements", robot, True))
    ps = model.parameters
    truth = ps.nominal.copy()
    for i, p in enumerate(ps):
        truth[i] += rng.normal(scale=1e-3 if p.unit == "m" else 2e-3)
        if p.name.endswith(".rz"):
            truth[i] += rng.normal(scale=0.01)  # joint-offset-like errors dominate
    truth[[ps.index(n) for n in ("tool.x", "tool.y", "tool.z")]] = (0.01, 0.02, 0.10)
    train = simulate_pose_set(model, truth, sample_configurations(model, 60, rng), rng, 1e-4, 0.0, True)
    valid = simulate_pose_set(model, truth, sample_configurations(model, 60, rng), rng, 1e-4, 0.0, True)
    train_csv, valid_csv = folder / "ur5_train.csv", folder / "ur5_valid.csv"
    _write_point_csv(train_csv, train)
    _write_point_csv(valid_csv, valid)
    return robot, train, valid, example_robot_urdf("ur5"), train_csv, valid_csv


def _figaroh_child(urdf: str, config: str, model_class: str) -> None:
    """One FIGAROH fit in this process (``--figaroh-child``): what a user's script of FIGAROH runs."""
    seconds, (train, valid) = figaroh_fit(Path(urdf), Path(config), model_class)()
    print(f"{train:.9g} {valid:.9g}")


def _process(argv: list[str]) -> tuple[float, float, str]:
    """(wall s, cpu s, stdout) of one child process."""
    import subprocess

    t0 = time.monotonic()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    out = proc.stdout.read() if proc.stdout is not None else ""
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.monotonic() - t0
    if os.waitstatus_to_exitcode(status):
        raise RuntimeError(f"{argv[:3]} exited {os.waitstatus_to_exitcode(status)}")
    return wall, usage.ru_utime + usage.ru_stime, out


def processes(data: Path, repeats: int) -> None:
    """Whole processes on TIAGo (module docstring): pincal's command line against a FIGAROH script."""
    import shutil

    from pincal.kinds.pose_set import write_pose_set

    robot, train, valid, urdf, train_csv, valid_csv = tiago_problem(data)
    pincal = shutil.which("pincal") or "pincal"
    print(
        "\n| TIAGo, whole processes | pincal wall [s] | FIGAROH wall [s] | speed-up (wall) "
        "| pincal cpu [s] | FIGAROH cpu [s] | speed-up (cpu) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        poses = folder / "train.csv"
        write_pose_set(poses, train)
        fig_urdf = _strip_meshes(urdf, folder)
        config = _figaroh_config(folder, list(robot.joint_names), "wrist_ft_tool_link", train_csv, valid_csv)
        for cls in CLASSES:
            preset, _, extra = cls.partition(" + ")
            ours = [pincal, "-q", "calibrate", str(poses), "--robot", str(urdf), "--frame", "arm_7_link"]
            ours += ["--preset", preset] + (["--regularize", "workspace"] if extra else [])
            theirs = [sys.executable, __file__, "--figaroh-child", str(fig_urdf), str(config), cls]
            pairs = [(_process(ours), _process(theirs)) for _ in range(repeats + 1)][1:]
            med = statistics.median
            print(
                f"| {cls} | {med(a[0] for a, _ in pairs):.3f} | {med(b[0] for _, b in pairs):.3f} "
                f"| {med(b[0] / a[0] for a, b in pairs):.1f}x | {med(a[1] for a, _ in pairs):.3f} "
                f"| {med(b[1] for _, b in pairs):.3f} | {med(b[1] / a[1] for a, b in pairs):.1f}x |"
            )
            sys.stdout.flush()


def main() -> int:
    """Run both toolboxes on every problem and print a Markdown table."""
    if len(sys.argv) == 5 and sys.argv[1] == "--figaroh-child":
        _figaroh_child(*sys.argv[2:])
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="timing repeats (median)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated ur5")
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "tiago")
    parser.add_argument("--no-figaroh", action="store_true", help="run pincal only")
    parser.add_argument("--processes", action="store_true", help="TIAGo as whole processes (module docstring)")
    args = parser.parse_args()
    # each fit's notes (e.g. the parameters fixed as not identifiable) once per fit would flood the table
    logging.getLogger("pincal").setLevel(logging.ERROR)
    try:
        import figaroh  # noqa: F401

        have_figaroh = not args.no_figaroh
    except ImportError:
        have_figaroh = False
        print("figaroh is not installed (pip install figaroh): pincal only")
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; load average {os.getloadavg()[0]:.2f}"
    )
    if args.processes:
        if not have_figaroh or not args.data.is_dir():
            print("--processes needs FIGAROH and the TIAGo data")
            return 1
        processes(args.data, args.repeats)
        return 0
    print(
        "\n| problem | model | pincal train [mm] | pincal valid [mm] | pincal time [s] "
        "| FIGAROH train [mm] | FIGAROH valid [mm] | FIGAROH time [s] | speed-up |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        problems = []
        if args.data.is_dir():
            # FIGAROH's own TIAGo setup measures from wrist_ft_tool_link (a fixed offset from
            # arm_7_link, which pincal uses: the tool point absorbs the difference)
            problems.append(("TIAGo mocap",) + tiago_problem(args.data) + ("wrist_ft_tool_link",))
        else:
            print(f"(TIAGo data not found at {args.data}: skipped)")
        problems.append(("ur5 simulated",) + ur5_problem(args.seed, folder) + ("tool0",))
        for name, robot, train, valid, urdf, train_csv, valid_csv, fig_tool in problems:
            classes = CLASSES if name.startswith("TIAGo") else CLASSES[1:]
            fig_urdf = _strip_meshes(urdf, folder) if have_figaroh else None
            joints = list(robot.joint_names)
            config = _figaroh_config(folder, joints, fig_tool, train_csv, valid_csv) if have_figaroh else None
            for cls in classes:
                ours = pincal_fit(robot, cls, train, valid)
                theirs = figaroh_fit(fig_urdf, config, cls) if have_figaroh else None
                # interleaved, pair by pair: the machine's speed drifts, a ratio within a pair does not
                pairs = [(ours(), theirs() if theirs else None) for _ in range(args.repeats)]
                t_p = statistics.median(a[0] for a, _ in pairs)
                tr_p, va_p = pairs[-1][0][1]
                row = f"| {name} | {cls} | {tr_p * 1e3:.3f} | {va_p * 1e3:.3f} | {t_p:.4f} |"
                if theirs is not None:
                    t_f = statistics.median(b[0] for _, b in pairs if b is not None)
                    ratio = statistics.median(b[0] / a[0] for a, b in pairs if b is not None)
                    tr_f, va_f = pairs[-1][1][1]  # type: ignore[index]
                    row += f" {tr_f * 1e3:.3f} | {va_f * 1e3:.3f} | {t_f:.4f} | {ratio:.0f}x |"
                else:
                    row += " - | - | - | - |"
                print(row)
                sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
