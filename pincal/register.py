"""Registration of the measurement frames: the base frame and the tool, before identification.

A calibration starts from the nominal kinematics registered onto the data: the base frame
``T_base_ref`` and the tool (point or frame) are found first in closed form, then polished by
least squares with every other parameter at its nominal value.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pincal.calibration_model import CalibrationModel
from pincal.identifiability import scale_columns
from pincal.parameters import Kind
from pincal.poses import PoseSet
from pincal.presets import base_to_rpy
from pincal.solvers import solve


def register_base(model: CalibrationModel, theta: np.ndarray, poses: PoseSet) -> dict[str, float]:
    """Closed-form ``T_base_ref`` that best fits ``poses`` under the kinematics of ``theta``.

    Points: ``p_base = T_base_ref p_ref`` by least-squares registration (Kabsch/Umeyama with
    the reflection guard) of the measured points onto the predicted ones; full poses use the
    same registration of the measured frame origins, refined by LM later. Returns
    ``X Y Z Rx Ry Rz``.
    """
    from pincal.measurement.registration import kabsch  # noqa: PLC0415

    R_bf, p_bf, _ = model.forward(theta, poses)
    del R_bf
    ps = model.parameters
    # tool offset of theta is already inside p_bf (frame placement); register points.
    T, _ = kabsch(poses.position, p_bf)  # maps ref coordinates into base
    vals = base_to_rpy(T)
    for name in vals:
        ps.index(name)
    return vals


def register_frames(model: CalibrationModel, poses: PoseSet, iterations: int = 8) -> dict[str, float]:
    """Closed-form base frame and tool (point or frame) for the kinematics of the nominal values.

    Alternates (i) the rotation of ``T_base_ref`` by Kabsch registration of the measured points
    onto the predicted tool points and (ii) the tool point ``t`` (in the measured frame) and the
    base translation by linear least squares of ``R_b p_meas + p_b = p_f + R_f t``. For full
    poses the tool rotation is the SO(3) (chordal) mean of ``R_f^T R_b R_meas``. Returns values
    of the base (``X .. Rz``) and tool (``tool.*``) parameters present in the set.
    """
    from pincal.measurement.registration import kabsch  # noqa: PLC0415

    ps = model.parameters
    tool = [p for p in ps if p.kind == Kind.TOOL]
    theta = ps.nominal.copy()
    for p in tool:
        theta[ps.index(p.name)] = p.urdf_value
    R_f, p_f, _ = model.forward(theta, poses)
    R_f, p_f = R_f.copy(), p_f.copy()
    m = len(poses)
    t = np.zeros(3)
    A = np.zeros((3 * m, 6))
    A[:, :3] = R_f.reshape(3 * m, 3)
    A[:, 3:] = -np.tile(np.eye(3), (m, 1))
    for _ in range(iterations):
        T, _ = kabsch(poses.position, p_f + np.einsum("nij,j->ni", R_f, t))
        if not tool:
            break
        rhs = (poses.position @ T.rotation.T - p_f).ravel()
        sol, *_ = np.linalg.lstsq(A, rhs, rcond=None)
        t = sol[:3]
    T, _ = kabsch(poses.position, p_f + np.einsum("nij,j->ni", R_f, t))
    values = base_to_rpy(T)
    by_motion = {p.motion: p for p in tool}
    for k, axis in enumerate("xyz"):
        if f"t{axis}" in by_motion:
            values[by_motion[f"t{axis}"].name] = by_motion[f"t{axis}"].urdf_value + float(t[k])
    if "rx" in by_motion and not poses.position_only:
        M = np.sum(np.transpose(R_f, (0, 2, 1)) @ T.rotation @ poses.rotation, axis=0)
        U, _, Vt = np.linalg.svd(M)
        R_tool = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0]) @ Vt
        rx, ry, rz = pin.rpy.matrixToRpy(R_tool)
        for mot, v in (("rx", rx), ("ry", ry), ("rz", rz)):
            values[by_motion[mot].name] = by_motion[mot].urdf_value + float(v)
    return {k: v for k, v in values.items() if k in ps.names}


def register(model: CalibrationModel, poses: PoseSet) -> dict[str, float]:
    """Base and tool values registering the nominal kinematics onto ``poses``.

    A closed-form start (:func:`register_frames`) refined by least squares over the base and
    tool parameters, every other parameter at its nominal value. Starting the calibration from
    this registered nominal keeps the identifiability analysis away from the degenerate point
    "tool at the flange origin", where wrist offsets have zero columns.
    """
    ps = model.parameters
    start = register_frames(model, poses)
    cols = np.array([ps.index(n) for n in ps.names if ps[n].kind in (Kind.BASE, Kind.TOOL)], dtype=int)
    theta = ps.values(start)

    def fun(x: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        th = theta.copy()
        th[cols] = x
        ev = model.evaluate(th, poses, jacobian=jac, columns=cols)
        return ev.residual, ev.jacobian

    # base + tool are identifiable from any non-degenerate data: a plain LM polish suffices
    scale = 1.0 / scale_columns(ps, tuple(ps.names[i] for i in cols), model.length)
    sol = solve(fun, theta[cols], scale, np.full(cols.size, -np.inf), np.full(cols.size, np.inf), "lm")
    return {ps.names[i]: float(v) for i, v in zip(cols, sol.x, strict=True)}
