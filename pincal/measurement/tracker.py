"""Tracker exports: the CSV layout of NDI's Combined API sample logger (DESIGN).

One row per tracker frame: ``#Tools``, then per tool the block
``ToolInfo,Frame#,PortHandle,Face#,timespec_s,timespec_ns,TransformStatus,Q0,Qx,Qy,Qz,Tx,Ty,Tz,
Error,#Markers`` followed by ``Marker<k>.Status,Tx,Ty,Tz`` per marker. Q0 is the scalar part;
positions are in mm in the tracker frame; time is ``timespec_s + 1e-9 timespec_ns`` on the
tracker clock. A block whose ``TransformStatus`` is not ``Enabled`` carries no pose: it is
counted as missing and its numbers are never used. Quaternions are renormalised when slightly
off (counted) and rejected when far off (counted as missing).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pincal.exceptions import DataError
from pincal.geometry.rigid import matrix_to_quat, quat_to_matrix
from pincal.io.text import CsvWriter, freeze_field, parse_number, read_csv_rows
from pincal.io.transaction import write_file

BLOCK = (
    "ToolInfo",
    "Frame#",
    "PortHandle",
    "Face#",
    "timespec_s",
    "timespec_ns",
    "TransformStatus",
    "Q0",
    "Qx",
    "Qy",
    "Qz",
    "Tx",
    "Ty",
    "Tz",
    "Error",
    "#Markers",
)
MARKER = ("Status", "Tx", "Ty", "Tz")
QUAT_RENORM_TOL = 1e-3  # |norm - 1| above this (and below the next) is renormalised, counted
QUAT_REJECT_TOL = 0.05  # above this the block is treated as missing, counted


@dataclass(frozen=True, eq=False)
class ToolTrack:
    """One tool's track through a tracker log.

    Attributes:
        name: Tool name (``ToolInfo``).
        frame: Tracker frame numbers, shape ``(n,)``.
        time: Tracker-clock time [s], shape ``(n,)``.
        valid: Whether the block holds a pose.
        quaternion: ``(qx, qy, qz, qw)`` of ``T_trk_tool``, NaN where invalid.
        position: ``p_trk_tool`` [m], NaN where invalid.
        error: Tracker fit RMS [m].
        markers: Marker positions [m], shape ``(n, k, 3)``, NaN where not seen.
        renormalised: Quaternions renormalised (slightly off unit norm).
        rejected: Quaternions far off unit norm, treated as missing.
    """

    name: str
    frame: np.ndarray
    time: np.ndarray
    valid: np.ndarray
    quaternion: np.ndarray
    position: np.ndarray
    error: np.ndarray
    markers: np.ndarray
    renormalised: int = 0
    rejected: int = 0

    def __post_init__(self) -> None:
        for name in ("frame", "time", "valid", "quaternion", "position", "error", "markers"):
            freeze_field(self, name)

    @property
    def missing(self) -> int:
        """Frames without a pose."""
        return int(np.sum(~self.valid))


@dataclass(frozen=True, eq=False)
class TrackerLog:
    """All tool tracks of one tracker export.

    Attributes:
        tools: Track per tool name.
        source: File it was read from.
    """

    tools: dict[str, ToolTrack]
    source: str | None = None

    def track(self, name: str) -> ToolTrack:
        """Track of tool ``name``; DataError listing the tools if absent."""
        if name not in self.tools:
            raise DataError(f"tool {name!r} does not appear; tools in the log: {', '.join(self.tools)}", self.source)
        return self.tools[name]


def _check_header(header: list[str], src: str) -> None:
    if header[0] != "#Tools":
        raise DataError(f"first column must be '#Tools', got {header[0]!r}", src)
    if tuple(header[1 : 1 + len(BLOCK)]) != BLOCK:
        got = header[1 : 1 + len(BLOCK)]
        bad = next(
            (f"{e!r} expected, {g!r} found" for e, g in zip(BLOCK, got, strict=False) if e != g),
            f"header has {len(got)} block columns, {len(BLOCK)} expected",
        )
        raise DataError(f"header is not the NDI Combined API layout: {bad}", src)


def _integer(text: str, r: int, column: str, src: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise DataError(f"row {r}, column {column}: {text!r} is not an integer", src) from None


def _markers(marks: list[str], r: int, src: str) -> list[list[float]]:
    out = []
    for k in range(len(marks) // 4):
        if marks[4 * k].strip() == "OK":
            out.append(
                [parse_number(marks[4 * k + 1 + j], r, f"Marker{k}.{MARKER[1 + j]}", src) * 1e-3 for j in range(3)]
            )
        else:
            out.append([math.nan] * 3)
    return out


def _block(row: list[str], pos: int, r: int, src: str) -> tuple[str, dict, int]:
    """One tool block of row ``r`` starting at column ``pos``: its name, values and the next column."""
    block = row[pos : pos + len(BLOCK)]
    if len(block) < len(BLOCK):
        raise DataError(f"row {r}: truncated tool block at column {pos + 1}", src)
    name = block[0].strip()
    nmark = _integer(block[15], r, "#Markers", src)
    marks = row[pos + len(BLOCK) : pos + len(BLOCK) + 4 * nmark]
    if len(marks) < 4 * nmark:
        raise DataError(f"row {r}: tool {name} announces {nmark} markers, the row is shorter", src)
    status = block[6].strip()
    if status == "Enabled":
        q = [parse_number(block[7 + k], r, BLOCK[7 + k], src) for k in range(4)]
        p = [parse_number(block[11 + k], r, BLOCK[11 + k], src) * 1e-3 for k in range(3)]
        e = parse_number(block[14], r, "Error", src) * 1e-3
    else:
        q, p, e = [math.nan] * 4, [math.nan] * 3, math.nan
    values = {
        "frame": int(parse_number(block[1], r, "Frame#", src)),
        "time": parse_number(block[4], r, "timespec_s", src) + 1e-9 * parse_number(block[5], r, "timespec_ns", src),
        "status": status,
        "row": r,
        "q": q,
        "p": p,
        "err": e,
        "m": _markers(marks, r, src),
    }
    return name, values, pos + len(BLOCK) + 4 * nmark


def _check_frame_numbers(name: str, frames: np.ndarray, rows: list[int], src: str) -> None:
    """A tool's frame numbers increase row by row: they pair its blocks with the other tools' (:func:`relative_poses`).

    Raises:
        DataError: A frame number repeated (every one 0: a logger that does not number its
            frames) or smaller than the one before (a counter that wrapped), row and column named.
    """
    step = np.diff(frames)
    if not np.any(step <= 0):
        return
    i = int(np.flatnonzero(step <= 0)[0])
    here, before = int(frames[i + 1]), int(frames[i])
    where = f"row {rows[i + 1]}, column Frame#: tool {name}'s frame number {here}"
    if step[i] == 0 and np.all(frames == frames[0]):
        cause = f"every frame number of tool {name} is {here}: the logger does not number its frames"
    elif step[i] == 0:
        cause = f"{where} repeats row {rows[i]}'s"
    else:
        cause = f"{where} follows {before} (row {rows[i]}): the frame counter wrapped or was reset"
    raise DataError(
        f"{cause}; pincal pairs the tools' blocks by their frame numbers, which must increase (renumber the "
        "frames, e.g. by row, keeping the tools of one row on one number)",
        src,
    )


def _track(name: str, a: dict[str, list], src: str) -> ToolTrack:
    """The track of one tool from its accumulated block values."""
    time = np.array(a["time"])
    dt = np.diff(time)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        kind = "duplicated" if dt[i] == 0 else "unsorted"
        raise DataError(
            f"row {a['row'][i + 1]}: {kind} timestamp for tool {name} ({time[i + 1]:.9f} s after {time[i]:.9f} s)",
            src,
        )
    _check_frame_numbers(name, np.array(a["frame"]), a["row"], src)
    qwxyz = np.array(a["q"], dtype=float)
    valid = np.array([s == "Enabled" for s in a["status"]])
    with np.errstate(over="ignore"):  # absurd values: an inf norm, rejected below
        norms = np.linalg.norm(qwxyz, axis=1)
    off = valid & (np.abs(norms - 1) > QUAT_RENORM_TOL)
    rejected = valid & (np.abs(norms - 1) > QUAT_REJECT_TOL)
    valid = valid & ~rejected
    quat = np.full((len(time), 4), np.nan)
    quat[valid] = qwxyz[valid][:, [1, 2, 3, 0]] / norms[valid][:, None]
    positions = np.array(a["p"], dtype=float)
    positions[~valid] = np.nan
    nmax = max(len(m) for m in a["m"])
    markers = np.full((len(time), nmax, 3), np.nan)
    for i, mk in enumerate(a["m"]):
        if mk:
            markers[i, : len(mk)] = mk
    return ToolTrack(
        name,
        np.array(a["frame"]),
        time,
        valid,
        quat,
        positions,
        np.array(a["err"]),
        markers,
        int(np.sum(off & ~rejected)),
        int(np.sum(rejected)),
    )


def read_tracker_csv(path: str | Path) -> TrackerLog:
    """Read a tracker export.

    Raises:
        DataError: Missing or empty file, a wrong header, malformed rows, non-numeric or NaN
            values in an Enabled block, unsorted or duplicated timestamps (file, row, column).
    """
    src = str(path)
    rows = read_csv_rows(path, "tracker file", "a header starting with '#Tools'")
    _check_header([c.strip() for c in rows[0][1]], src)
    if len(rows) < 2:
        raise DataError("no tracker frames: the file has a header only", src)
    acc: dict[str, dict[str, list]] = {}
    for r, row in rows[1:]:
        pos = 1
        for _ in range(_integer(row[0], r, "#Tools", src)):
            name, values, pos = _block(row, pos, r, src)
            a = acc.setdefault(name, {k: [] for k in values})
            for k, v in values.items():
                a[k].append(v)
    return TrackerLog({name: _track(name, a, src) for name, a in acc.items()}, src)


def write_tracker_csv(path: str | Path, tracks: list[ToolTrack]) -> None:
    """Write tracks (same frames for every tool) in the NDI layout, atomically.

    Invalid blocks are written with status ``Missing`` and empty numbers.
    """
    n = len(tracks[0].time)
    with io.StringIO() as fh:
        w = CsvWriter(fh)
        header = ["#Tools"]
        for t in tracks:
            header += list(BLOCK)
            for k in range(t.markers.shape[1]):
                header += [f"Marker{k}.Status", "Tx", "Ty", "Tz"]
        w.writerow(header)
        for i in range(n):
            row: list[str] = [str(len(tracks))]
            for t in tracks:
                sec = math.floor(t.time[i])
                ns = int(round((t.time[i] - sec) * 1e9))
                if ns >= 1_000_000_000:
                    sec, ns = sec + 1, ns - 1_000_000_000
                k = t.markers.shape[1]
                if t.valid[i]:
                    qx, qy, qz, qw = t.quaternion[i]
                    p = t.position[i] * 1e3
                    nums = [
                        f"{qw:.6f}",
                        f"{qx:.6f}",
                        f"{qy:.6f}",
                        f"{qz:.6f}",
                        f"{p[0]:.4f}",
                        f"{p[1]:.4f}",
                        f"{p[2]:.4f}",
                        f"{t.error[i] * 1e3:.4f}",
                    ]
                    status = "Enabled"
                else:
                    nums = [""] * 8
                    status = "Missing"
                row += [t.name, str(int(t.frame[i])), "0A", "0", str(sec), str(ns), status, *nums, str(k)]
                for j in range(k):
                    m = t.markers[i, j]
                    if np.all(np.isfinite(m)):
                        row += ["OK", *(f"{v * 1e3:.4f}" for v in m)]
                    else:
                        row += ["Missing", "", "", ""]
            w.writerow(row)
        write_file(path, fh.getvalue())


@dataclass(frozen=True, eq=False)
class RelativePoses:
    """``T_ref_tool`` in every frame where both tools are seen.

    Attributes:
        time: Tracker-clock time [s].
        rotation: ``R_ref_tool``, shape ``(n, 3, 3)``.
        position: ``p_ref_tool`` [m], shape ``(n, 3)``.
        counts: Frames in the log, frames with both tools, missing per tool.
    """

    time: np.ndarray
    rotation: np.ndarray
    position: np.ndarray
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("time", "rotation", "position"):
            freeze_field(self, name)


def relative_poses(log: TrackerLog, tool: str = "platform", reference: str = "reference") -> RelativePoses:
    """Pose of ``tool`` in ``reference`` for each frame in which both are seen.

    ``T_ref_tool = T_trk_ref^-1 T_trk_tool``: the tracker's own frame (which moves with the
    tripod) cancels out.

    Raises:
        DataError: A tool absent from the log, or never seen (Missing throughout).
    """
    a, b = log.track(tool), log.track(reference)
    for t in (a, b):
        if not t.valid.any():
            raise DataError(f"tool {t.name} is missing in all {len(t.time)} frames", log.source)
    fa = {int(f): i for i, f in enumerate(a.frame)}
    both = [(fa[int(f)], j) for j, f in enumerate(b.frame) if int(f) in fa and a.valid[fa[int(f)]] and b.valid[j]]
    if not both:
        raise DataError(f"tools {tool} and {reference} are never seen in the same frame", log.source)
    ia, ib = np.array(both).T
    Ra, pa = quat_to_matrix(a.quaternion[ia]), a.position[ia]
    Rb, pb = quat_to_matrix(b.quaternion[ib]), b.position[ib]
    RbT = np.transpose(Rb, (0, 2, 1))
    R = RbT @ Ra
    p = np.einsum("nij,nj->ni", RbT, pa - pb)
    counts = {
        "frames": len(a.time),
        "both": len(ia),
        f"missing_{tool}": a.missing,
        f"missing_{reference}": b.missing,
        "renormalised": a.renormalised + b.renormalised,
        "rejected": a.rejected + b.rejected,
    }
    return RelativePoses(a.time[ia], R, p, counts)


def recompute_from_markers(track: ToolTrack, tool) -> ToolTrack:
    """The track with each pose recomputed by registering ``tool``'s markers to the observed ones.

    Frames where any marker is unseen become invalid; ``error`` is the registration RMS [m].
    """
    n = len(track.time)
    quat = np.full((n, 4), np.nan)
    pos = np.full((n, 3), np.nan)
    err = np.full(n, np.nan)
    valid = np.zeros(n, dtype=bool)
    for i in range(n):
        obs = track.markers[i, : tool.markers.shape[0]]
        if np.all(np.isfinite(obs)):
            T, rms = tool.pose_from_markers(obs)
            quat[i] = matrix_to_quat(T.rotation[None])[0]
            pos[i], err[i], valid[i] = T.translation, rms, True
    return ToolTrack(track.name, track.frame, track.time, valid, quat, pos, err, track.markers)
