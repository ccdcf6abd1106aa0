"""The compiled evaluation kernel (``pincal/_kernel.cpp``), when it was built, and the switch.

One call runs the whole per-pose loop of an evaluation in C++ over Pinocchio's own
``forwardKinematics`` and ``computeJointKinematicRegressor`` (header-only, on a model the
kernel builds from the twin's joint types, parents and axes): the predicted frames, their body
twists and, for a pose set, the residuals and the Jacobian. A calibration model hands the
kernel its placement chains once (:meth:`Kernel.set_targets`); an evaluation then passes the
parameter values and the slot maps of the evaluated columns (:meth:`Kernel.prepare`),
and the kernel evaluates the chains too. It computes what the pure-Python path computes,
formula for formula (``tests/test_kernel.py``: both agree to 1e-12; the sums are not in the
same order, so the last bits may differ).

Also :func:`pivoted_columns` (the identifiability analysis's column pivoting), :func:`lm_step`
(Levenberg-Marquardt's damped step), :meth:`Pass.levenberg_marquardt` (Levenberg-Marquardt's
whole loop over one pose set's pass: :func:`pincal.solvers.levenberg_marquardt`'s steps, tests
and damping schedule, with the normal equations in Eigen; used up to
``pincal.residuals.pose.COMPILED_LOOP_ROWS`` rows, below which it was measured faster than the
Python loop: no bookkeeping in Python, one Jacobian buffer reused) and :func:`register_loop` (the
registration's Kabsch loop).

The kernel is optional. It is used when

* the extension was built at install time (``available()``; no C++ compiler: no kernel);
* every twin joint is a revolute, prismatic or unbounded-revolute joint (otherwise a model
  stays on the Python path);
* it is not switched off: ``PINCAL_KERNEL=python`` in the environment, or :func:`use`.

Threads: ``PINCAL_THREADS`` (default: all cores) threads share the poses of a large evaluation
(from 1,000 poses a thread); each pose writes only its own rows, so the result does not depend
on the thread count.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import logging
import math
import operator
import os
import time
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pinocchio as pin

log = logging.getLogger("pincal")

_TYPES = {
    "JointModelRX": 0,
    "JointModelRY": 1,
    "JointModelRZ": 2,
    "JointModelRevoluteUnaligned": 3,
    "JointModelPX": 4,
    "JointModelPY": 5,
    "JointModelPZ": 6,
    "JointModelPrismaticUnaligned": 7,
    "JointModelRUBX": 8,
    "JointModelRUBY": 9,
    "JointModelRUBZ": 10,
    "JointModelRevoluteUnboundedUnaligned": 11,
}

#: The C interface this module calls (``PINCAL_KERNEL_ABI`` in ``_kernel.cpp``).
_ABI = 7

#: ``PINCAL_KERNEL`` values that switch the kernel off, and those that keep it on.
KERNEL_OFF = ("python", "0", "off", "no", "false")
KERNEL_ON = ("", "1", "on", "yes", "true", "kernel")


def _kernel_switch(value: str) -> bool:
    """Whether ``PINCAL_KERNEL=value`` leaves the kernel on; an unknown value says so (and keeps it on)."""
    v = value.strip().lower()
    if v in KERNEL_OFF:
        return False
    if v not in KERNEL_ON:
        log.warning(
            "PINCAL_KERNEL=%r is not one of %s (off) or %s (on): the kernel stays on",
            value,
            "/".join(KERNEL_OFF),
            "/".join(x for x in KERNEL_ON if x),
        )
    return True


_enabled = _kernel_switch(os.environ.get("PINCAL_KERNEL", ""))

# pointers go over as addresses (``ndarray.ctypes.data``): half the cost of ``data_as``
_D = _I = ctypes.c_void_p
_CORES = os.cpu_count() or 1


@cache
def _library() -> ctypes.CDLL | None:
    spec = importlib.util.find_spec("pincal._kernel")
    if spec is None or spec.origin is None:
        return None
    try:
        lib = ctypes.CDLL(spec.origin)
        lib.pincal_kernel_abi.restype = ctypes.c_int
        lib.pincal_kernel_abi.argtypes = []
        abi = lib.pincal_kernel_abi()
    except (OSError, AttributeError):
        return None
    if abi != _ABI:  # a library built from another pincal/_kernel.cpp: its arguments differ
        log.warning("%s is a kernel of interface %d, not %d: not used (reinstall pincal)", spec.origin, abi, _ABI)
        return None
    lib.pincal_kernel_new.restype = ctypes.c_void_p
    lib.pincal_kernel_new.argtypes = [ctypes.c_int, _I, _I, _D]
    lib.pincal_kernel_free.restype = None
    lib.pincal_kernel_free.argtypes = [ctypes.c_void_p]
    lib.pincal_kernel_nq.restype = ctypes.c_int
    lib.pincal_kernel_nq.argtypes = [ctypes.c_void_p]
    lib.pincal_kernel_set_targets.restype = ctypes.c_int
    lib.pincal_kernel_set_targets.argtypes = [
        ctypes.c_void_p, ctypes.c_int, _I, _I, _I, _I, _D, ctypes.c_int, _D, _D, ctypes.c_int, _D,
    ]  # fmt: skip
    lib.pincal_kernel_evaluate_theta.restype = ctypes.c_int
    lib.pincal_kernel_evaluate_theta.argtypes = [
        ctypes.c_void_p, _D, ctypes.c_int, ctypes.c_int, _D, ctypes.c_int,
        ctypes.c_int, _D, _I, ctypes.c_int, _D, _I, ctypes.c_int, _D, _I,
        _D, _D, _D, _D, _D, ctypes.c_double, ctypes.c_int, _D, _D, _D, _D, ctypes.c_int, _D,
    ]  # fmt: skip
    lib.pincal_kernel_lm.restype = ctypes.c_int
    lib.pincal_kernel_lm.argtypes = [
        ctypes.c_void_p, _D, _I, ctypes.c_int, ctypes.c_int, _D, ctypes.c_int, ctypes.c_int, _D, _I, ctypes.c_int,
        _D, _I, ctypes.c_int, _D, _I, _D, _D, ctypes.c_double, _D, _D, _D, ctypes.c_int, _D, _D, _D, _D, _D, _D,
        _D, ctypes.c_int,
    ]  # fmt: skip
    lib.pincal_lm_step.restype = ctypes.c_int
    lib.pincal_lm_step.argtypes = [ctypes.c_int, _D, ctypes.c_double, ctypes.c_int, _D]
    lib.pincal_register_loop.restype = ctypes.c_int
    lib.pincal_register_loop.argtypes = [ctypes.c_int, _D, _D, _D, _D, _D, ctypes.c_int, _D]
    lib.pincal_pivoted_columns.restype = ctypes.c_int
    lib.pincal_pivoted_columns.argtypes = [ctypes.c_int, ctypes.c_int, _D, ctypes.c_int, ctypes.c_double, _I]
    return lib


def _float64(*arrays: np.ndarray) -> list[np.ndarray]:
    return [np.ascontiguousarray(a, dtype=np.float64) for a in arrays]


def lm_step(
    A: np.ndarray, g: np.ndarray, mu: float, z: np.ndarray, lo: np.ndarray, hi: np.ndarray, bounded: bool
) -> tuple[np.ndarray, float] | None:
    """:func:`pincal.solvers._trial_step` in C++: ``(z_new, predicted)``, or None (no kernel, a failed solve).

    The same steps (active set, stops on the bounds, clipping, predicted decrease); the LU
    solves are Eigen's, so the last bits differ from numpy's.
    """
    lib = _library() if _enabled else None
    if lib is None:
        return None
    n = z.size
    if A.shape != (n, n) or not g.shape == lo.shape == hi.shape == z.shape == (n,):
        return None
    packed = np.concatenate([A.ravel(), g, z, lo, hi]).astype(np.float64, copy=False)  # one address, not five
    out = np.empty(n + 1)
    if lib.pincal_lm_step(n, packed.ctypes.data, float(mu), int(bool(bounded)), out.ctypes.data) != 0:
        return None
    return out[:n], float(out[n])


def register_loop(
    P: np.ndarray, P0: np.ndarray, pb: np.ndarray, Rb: np.ndarray, A_pinv: np.ndarray, iterations: int, t: np.ndarray
) -> np.ndarray | None:
    """The alternation of :func:`pincal.frames.register_frames` in C++: the tool point, or None (no kernel)."""
    lib = _library() if _enabled else None
    if lib is None:
        return None
    P, P0, pb, Rb, A_pinv, t = _float64(P, P0, pb, Rb, A_pinv, t)
    m = P.shape[0]
    if P.shape != (m, 3) or P0.shape != (m, 3) or pb.shape != (m, 3) or Rb.shape != (m, 3, 3):
        return None
    if A_pinv.shape != (6, 3 * m) or t.shape != (3,):
        return None
    t = t.copy()
    status = lib.pincal_register_loop(m, _ptr(P), _ptr(P0), _ptr(pb), _ptr(Rb), _ptr(A_pinv), int(iterations), _ptr(t))
    return None if status != 0 else t


def pivoted_columns(A: np.ndarray, rank: int, tie: float) -> np.ndarray | None:
    """:func:`pincal.identifiability.pivoted_columns` in C++, or None (no kernel, or a step it leaves to Python)."""
    lib = _library() if _enabled else None
    A = np.asarray(A)
    if lib is None or A.ndim != 2 or not np.isrealobj(A):
        return None
    A = np.ascontiguousarray(A, dtype=float)
    order = np.empty(A.shape[1], dtype=np.intc)
    if lib.pincal_pivoted_columns(A.shape[0], A.shape[1], _ptr(A), int(rank), float(tie), _ptr(order)) != 0:
        return None
    return order.astype(int)


def available() -> bool:
    """True when the compiled kernel was built and loads."""
    return _library() is not None


def enabled() -> bool:
    """True when models use the kernel (built and not switched off)."""
    return _enabled and available()


@contextlib.contextmanager
def use(on: bool) -> Iterator[None]:
    """Switch the kernel on or off for models created inside the ``with`` block."""
    global _enabled
    before = _enabled
    _enabled = bool(on)
    try:
        yield
    finally:
        _enabled = before


def threads() -> int:
    """Threads of a large evaluation: ``PINCAL_THREADS`` or every core."""
    value = os.environ.get("PINCAL_THREADS", "")
    if not value.strip():
        return _CORES
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        _warn_threads(value)
        return _CORES
    return n


@cache
def _warn_threads(value: str) -> None:
    log.warning("PINCAL_THREADS=%r is not a whole number >= 1: using %d threads (every core)", value, _CORES)


def _ptr(a: np.ndarray | None) -> int | None:
    return None if a is None else a.ctypes.data


# ``ndarray.ctypes.data`` costs ~2 us (a Python object per call), a fifth of a small pass:
# the addresses of arrays passed again and again (a pose set's, a plan's columns) are kept,
# each with a weak reference that tells a live array from a new one of the same ``id``.
_addresses: dict[int, tuple[weakref.ref[np.ndarray], int]] = {}


def _address(a: np.ndarray | None) -> int | None:
    """``a.ctypes.data``, remembered while ``a`` lives (the data of a live array never moves)."""
    if a is None:
        return None
    hit = _addresses.get(id(a))
    if hit is not None and hit[0]() is a:
        return hit[1]
    address = a.ctypes.data
    if len(_addresses) >= 64:  # dead entries go at once; the live ones are found again
        _addresses.clear()
    _addresses[id(a)] = (weakref.ref(a), address)
    return address


def placement_rows(M: pin.SE3) -> np.ndarray:
    """``[R (row-major), t]`` of a placement, shape ``(12,)``: how the kernel reads placements."""
    return np.concatenate([M.rotation.ravel(), M.translation])


#: Codes of the elementary motions of a chain, as the kernel reads them.
MOTIONS = {"tx": 0, "ty": 1, "tz": 2, "rx": 3, "ry": 4, "rz": 5}
#: Codes of the kinds of chain target.
TARGET_KINDS = {"joint": 0, "frame": 1, "base": 2}


@dataclass(frozen=True)
class Targets:
    """The placement chains of a calibration model, as :meth:`Kernel.set_targets` passes them.

    Chain ``t`` owns slots ``starts[t]:starts[t + 1]`` of the slot values ``S_all @ theta``; its
    placement is ``N_t * chain`` (a joint's ``T_parent_joint``, the frame's ``T_joint_frame``)
    or, for the base, ``T_base_ref = chain``. Joints without a chain keep ``joint_rows``, the
    frame without one ``frame_row`` (:func:`placement_rows` layout).
    """

    kinds: np.ndarray  # (nt,) intc: TARGET_KINDS
    joints: np.ndarray  # (nt,) intc: twin joint index of a joint chain (else 0)
    starts: np.ndarray  # (nt + 1,) intc
    motions: np.ndarray  # (n_slots,) intc: MOTIONS
    N: np.ndarray  # (nt, 12)
    S_all: np.ndarray  # (n_slots, n_parameters)
    joint_rows: np.ndarray  # (nj, 12)
    frame_joint: int
    frame_row: np.ndarray  # (12,)


class Kernel:
    """The compiled kernel on one twin model (see the module docstring).

    Use :meth:`of` (None when the model has a joint the kernel does not know).
    """

    def __init__(self, handle: int, description: tuple[np.ndarray, np.ndarray, np.ndarray], nq: int, lib: ctypes.CDLL):
        self._handle: int | None = handle
        self._lib = lib
        self._description = description  # (types, parents, axes): what a copy is rebuilt from
        self.njoints = int(description[0].size)
        self.nq = nq
        #: Wall time of the last pass in C++ [s] (the ctypes call alone; for benchmarks).
        self.last_seconds = float("nan")
        self._targets: Targets | None = None
        self.n_parameters = 0

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        # a copy (copy, deepcopy, pickle) is a new C++ kernel of the same tree (and chains),
        # never the same handle
        return (_rebuild, (*self._description, self.nq, self._targets))

    @classmethod
    def of(cls, model: pin.Model) -> Kernel | None:
        """The kernel of ``model``'s tree, or None (not built, switched off, unknown joint)."""
        lib = _library() if _enabled else None
        if lib is None:
            return None
        nj = model.njoints - 1
        types = np.empty(nj, dtype=np.intc)
        parents = np.empty(nj, dtype=np.intc)
        axes = np.zeros((nj, 3))
        for j in range(1, model.njoints):
            joint = model.joints[j]
            code = _TYPES.get(joint.shortname())
            if code is None:
                return None
            types[j - 1] = code
            parents[j - 1] = model.parents[j]
            if code in (3, 7, 11):
                axes[j - 1] = joint.extract().axis
        return cls._build(lib, types, parents, axes, model.nq)

    @classmethod
    def _build(
        cls, lib: ctypes.CDLL, types: np.ndarray, parents: np.ndarray, axes: np.ndarray, nq: int
    ) -> Kernel | None:
        handle = lib.pincal_kernel_new(types.size, _ptr(types), _ptr(parents), _ptr(axes))
        if not handle:
            return None
        kernel = cls(handle, (types, parents, axes), nq, lib)
        if lib.pincal_kernel_nq(handle) != nq:
            return None
        return kernel

    def __del__(self) -> None:
        handle, self._handle = getattr(self, "_handle", None), None
        if handle:
            self._lib.pincal_kernel_free(handle)

    def set_targets(self, targets: Targets) -> None:
        """The chains :meth:`prepare` evaluates (a model's, once).

        Raises:
            ValueError: Arrays of the wrong shape or type, or a description the kernel refuses.
        """
        fields = ("kinds", "joints", "starts", "motions", "N", "S_all", "joint_rows", "frame_row")
        for name in fields:
            if not isinstance(getattr(targets, name), np.ndarray):
                raise ValueError(f"targets: {name} must be a numpy array, got {type(getattr(targets, name)).__name__}")
        nt, nj = targets.kinds.size, self.njoints
        try:
            frame_joint = operator.index(targets.frame_joint)
        except TypeError:
            raise ValueError(f"targets: frame_joint must be an integer, got {targets.frame_joint!r}") from None
        if not 0 <= frame_joint <= nj:
            raise ValueError(f"targets: frame_joint must be in 0..{nj}, got {frame_joint}")
        arrays = {
            "kinds": (targets.kinds, (nt,), np.intc),
            "joints": (targets.joints, (nt,), np.intc),
            "starts": (targets.starts, (nt + 1,), np.intc),
            "motions": (targets.motions, (int(targets.starts[-1]) if nt else 0,), np.intc),
            "N": (targets.N, (nt, 12), np.float64),
            "joint_rows": (targets.joint_rows, (nj, 12), np.float64),
            "frame_row": (targets.frame_row, (12,), np.float64),
        }
        for name, (a, shape, dtype) in arrays.items():
            if a.shape != shape or a.dtype != dtype or not a.flags.c_contiguous:
                raise ValueError(f"targets: {name} must be C-contiguous {np.dtype(dtype).name} of shape {shape}")
        S = targets.S_all
        if S.ndim != 2 or S.shape[0] != targets.motions.size or S.dtype != np.float64 or not S.flags.c_contiguous:
            raise ValueError("targets: S_all must be C-contiguous float64 of shape (slots, parameters)")
        status = self._lib.pincal_kernel_set_targets(
            self._handle, nt, _ptr(targets.kinds), _ptr(targets.joints), _ptr(targets.starts),
            _ptr(targets.motions), _ptr(targets.N), S.shape[1], _ptr(S), _ptr(targets.joint_rows),
            frame_joint, _ptr(targets.frame_row),
        )  # fmt: skip
        if status != 0:
            raise ValueError(f"the kernel refused the chain description (status {status})")
        self._targets = targets
        self.n_parameters = S.shape[1]

    def evaluate_theta(self, theta: np.ndarray, *args: Any, **kwargs: Any) -> dict[str, np.ndarray]:
        """One pass at parameter values ``theta``: ``prepare(*args, **kwargs)(theta)``.

        Raises:
            ValueError: No chains set, arguments of the wrong shape or type.
        """
        return self.prepare(*args, **kwargs)(theta)

    def prepare(
        self,
        Q: np.ndarray,
        maps: dict[str, tuple[np.ndarray, np.ndarray]] | None,
        n_columns: int = 0,
        base: bool = True,
        frames: bool = True,
        measured: tuple[np.ndarray, np.ndarray | None] | None = None,
        length: float = 1.0,
        jacobian: bool = True,
        kinematic: bool = False,
        both: bool = False,
    ) -> Pass:
        """One pass over the chains of :meth:`set_targets`, everything but theta checked and laid out once.

        The returned :class:`Pass` is called with parameter values ``theta`` again and again (a
        solve's evaluations): the checks, the output layout and the arguments of the C call are
        made here, not per call.

        ``maps``: per kind of target (``joint``, ``frame``, ``base``), ``(S_k, where_k)``: the
        kind's slot map of the evaluated columns (slots x its columns) and their positions
        among the ``n_columns``; None for no twists. ``base=False``: ``T_ref_base`` = identity
        (frames in the base frame).

        A call returns ``R`` ``(m, 3, 3)`` and ``p`` ``(m, 3)`` of ``T_ref_ee`` (with ``frames``),
        ``G`` ``(m, 6, n)`` (with ``maps`` and ``frames``) and, with ``measured = (p, R or
        None)``, ``residual``, ``J`` (with ``jacobian``), ``e_p`` and ``e_r`` (full poses); with
        ``both``, also ``J_other``: the other Jacobian of the same pass (the measured one with
        ``kinematic``).

        Raises:
            ValueError: No chains set, arguments of the wrong shape or type.
        """
        if self._targets is None:
            raise ValueError("no chains: call set_targets first")
        Q = self._configurations(Q)
        nc, blocks = self._maps(maps, n_columns)
        return Pass(self, Q, nc, blocks, maps is not None, base, frames, measured, length, jacobian, kinematic, both)

    def _maps(
        self, maps: dict[str, tuple[np.ndarray, np.ndarray]] | None, n_columns: object
    ) -> tuple[int, dict[str, tuple[int, np.ndarray | None, np.ndarray | None]]]:
        """The column count and, per kind, ``(n, S_k, where_k)`` of :meth:`evaluate_theta`'s maps, checked."""
        assert self._targets is not None
        slots = self._targets.motions.size
        unknown = sorted(set(maps or {}) - set(TARGET_KINDS))
        if unknown:
            raise ValueError(f"unknown kinds of target in the maps: {', '.join(unknown)} (expected joint, frame, base)")
        try:
            nc = operator.index(n_columns) if maps is not None else 0  # type: ignore[arg-type]
        except TypeError:
            raise ValueError(f"n_columns must be an integer, got {n_columns!r}") from None
        if nc < 0:
            raise ValueError(f"n_columns must be >= 0, got {nc}")
        blocks: dict[str, tuple[int, np.ndarray | None, np.ndarray | None]] = {}
        for kind in TARGET_KINDS:
            S_k, w_k = (maps or {}).get(kind, (None, None))
            if S_k is None or w_k is None:
                blocks[kind] = (0, None, None)
                continue
            if (
                not isinstance(S_k, np.ndarray)
                or not isinstance(w_k, np.ndarray)
                or S_k.dtype != np.float64
                or not S_k.flags.c_contiguous
                or w_k.dtype != np.intc
                or not w_k.flags.c_contiguous
                or w_k.ndim != 1
                or S_k.shape != (slots, w_k.size)
            ):
                raise ValueError(
                    f"{kind} map must be a C-contiguous float64 array ({slots}, n) with a C-contiguous intc "
                    "array of its n column positions"
                )
            blocks[kind] = (w_k.size, S_k, w_k)
        return nc, blocks

    def _configurations(self, Q: np.ndarray) -> np.ndarray:
        """``Q`` as a checked float64 array of shape ``(m, nq)``."""
        if np.iscomplexobj(Q):
            raise ValueError("configurations must be real numbers")
        Q = np.ascontiguousarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.nq:
            raise ValueError(f"configurations must have shape (m, {self.nq}), got {Q.shape}")
        return Q


class Pass:
    """One kind of kernel evaluation, prepared (:meth:`Kernel.prepare`): call it with theta.

    Holds the checked inputs (configurations, maps, measured poses) and the arguments of the C
    call; each call makes fresh outputs (the small ones share one buffer, theta's copy at its
    head; ``G`` and ``J`` have their own, so that dropping the Jacobian frees it).
    """

    def __init__(
        self,
        kernel: Kernel,
        Q: np.ndarray,
        nc: int,
        blocks: dict[str, tuple[int, np.ndarray | None, np.ndarray | None]],
        twists: bool,
        base: bool,
        frames: bool,
        measured: tuple[np.ndarray, np.ndarray | None] | None,
        length: float,
        jacobian: bool,
        kinematic: bool,
        both: bool = False,
    ):
        m = Q.shape[0]
        p_meas = R_meas = None
        k = 0
        if measured is not None:
            p_meas = np.ascontiguousarray(measured[0], dtype=float)
            R_meas = None if measured[1] is None else np.ascontiguousarray(measured[1], dtype=float)
            k = 3 if R_meas is None else 6
            if p_meas.shape != (m, 3) or (R_meas is not None and R_meas.shape != (m, 3, 3)):
                raise ValueError(f"measured positions (m, 3) and rotations (m, 3, 3) expected for m = {m}")
        # (column positions outside 0..nc-1 are refused by the C call itself, at every call)
        self.kernel = kernel
        self.n_parameters = kernel.n_parameters
        self._nc = nc
        self._keep = (Q, blocks, p_meas, R_meas)  # the arrays whose addresses the call passes
        n = self.n_parameters
        small = [("R", (m, 3, 3)), ("p", (m, 3))] if frames else []
        if measured is not None:
            small += [("residual", (m * k,)), ("e_p", (m, 3))] + ([("e_r", (m, 3))] if R_meas is not None else [])
        layout, offset = [], n  # theta's copy first
        for name, shape in small:
            size = math.prod(shape)
            layout.append((name, offset, offset + size, shape))
            offset += size
        self._layout = tuple(layout)
        self._size = offset
        self._offsets = {name: 8 * a for name, a, _, _ in layout}
        self._G = (m, 6, nc) if frames and twists else None
        self._J = (m * k, nc) if measured is not None and jacobian and twists else None
        self._both = both and self._J is not None
        (nJ, SJ, wJ), (nF, SF, wF), (nB, SB, wB) = blocks["joint"], blocks["frame"], blocks["base"]
        # (remembered addresses: a model evaluating a pose set again and again prepares again and again)
        self._head: tuple[int | None, ...] = (int(bool(base)), m, _address(Q), nc, nJ, _address(SJ), _address(wJ))
        self._head += (nF, _address(SF), _address(wF), nB, _address(SB), _address(wB))
        self._meas = (_address(p_meas), _address(R_meas), float(length), int(bool(kinematic)))
        self._threads = threads()

    def __call__(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        """The outputs at ``theta`` (see :meth:`Kernel.evaluate_theta`).

        Raises:
            ValueError: Complex theta, or not of the kernel's parameter count.
        """
        if np.iscomplexobj(theta):
            raise ValueError("theta must be real numbers")
        n = self.n_parameters
        if np.shape(theta) != (n,):
            raise ValueError(f"theta must have shape ({n},), got {np.shape(theta)}")
        buffer = np.empty(self._size)
        buffer[:n] = theta
        at = buffer.ctypes.data
        o = self._offsets
        out: dict[str, np.ndarray] = {name: buffer[a:b].reshape(shape) for name, a, b, shape in self._layout}
        G = J = None
        if self._G is not None:
            out["G"] = G = np.empty(self._G)
        J_other = None
        if self._J is not None:
            out["J"] = J = np.empty(self._J)
            if self._both:
                out["J_other"] = J_other = np.empty(self._J)
        kernel = self.kernel
        t0 = time.perf_counter()
        status = kernel._lib.pincal_kernel_evaluate_theta(
            kernel._handle, at, *self._head,
            at + o["R"] if "R" in o else None, at + o["p"] if "p" in o else None, _ptr(G), *self._meas,
            at + o["residual"] if "residual" in o else None, _ptr(J),
            at + o["e_p"] if "e_p" in o else None, at + o["e_r"] if "e_r" in o else None, self._threads,
            _ptr(J_other),
        )  # fmt: skip
        kernel.last_seconds = time.perf_counter() - t0
        if status == 1:
            raise ValueError(f"kernel arguments refused: column positions outside 0..{self._nc - 1}")
        if status != 0:
            raise RuntimeError(f"pincal kernel failed (status {status})")
        return out

    def levenberg_marquardt(
        self,
        theta: np.ndarray,
        columns: np.ndarray,
        z0: np.ndarray,
        scale: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        bounded: bool,
        options: tuple[float, ...],
        x_start: np.ndarray,
        start: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> dict[str, object] | None:
        """:func:`pincal.solvers.levenberg_marquardt`'s loop in C++ on this pass's residual.

        ``theta`` holds the other parameters; ``columns`` (this pass's columns) take ``x_start``
        first (``z0 = x_start / scale``), then ``z * scale``; ``start``: the residual and Jacobian
        at ``x_start`` when already evaluated (not evaluated again); ``lo``, ``hi`` are the
        scaled bounds; ``options`` = ``(max_iterations, gtol, xtol, ftol, ftol_rounding,
        min_damping, tau, traced)``. Returns ``x`` (the last accepted point, as evaluated),
        ``F``, ``iterations``, ``evaluations``, ``status`` (0 gradient, 1 step, 2 cost, 3
        stalled, 4 max_iterations), ``trace`` (per iteration up to ``traced``: ``[F, F_trial,
        predicted, rho, mu]``, NaN F where the iteration stopped before) and, when the loop's
        last evaluation was at the solution (``final``), its ``residual``, ``J``, ``e_p`` and
        ``e_r``; None when the C++ loop cannot run it (a pass without the measured Jacobian, or
        with frames, the kinematic Jacobian or both Jacobians; a damped system it could not
        solve, a cost or gradient that is not finite): run the Python loop. The kernel is
        locked for the whole loop (models sharing it wait for the solve).
        """
        n = self._nc
        if self._J is None or n < 1 or np.shape(columns) != (n,) or int(options[0]) < 1 or len(options) != 8:
            return None
        if self._meas[3] or "R" in self._offsets or self._both:  # (the loop writes the measured rows only)
            return None
        if not np.shape(z0) == np.shape(scale) == np.shape(lo) == np.shape(hi) == np.shape(x_start) == (n,):
            raise ValueError(f"z0, scale, lo, hi and x_start must have shape ({n},)")
        theta = np.ascontiguousarray(theta, dtype=float)
        if theta.shape != (self.n_parameters,):
            raise ValueError(f"theta must have shape ({self.n_parameters},), got {theta.shape}")
        cols = np.ascontiguousarray(columns, dtype=np.intc)
        packed = np.concatenate([z0, scale, lo, hi, x_start]).astype(np.float64, copy=False)
        r0 = J0 = None
        if start is not None:
            r0 = np.ascontiguousarray(start[0], dtype=float)
            J0 = np.ascontiguousarray(start[1], dtype=float)
            if r0.shape != (self._J[0],) or J0.shape != self._J:
                raise ValueError(f"start rows must have shapes ({self._J[0]},) and {self._J}")
        opts = np.array(options, dtype=float)
        traced = int(options[7])
        buffer = np.empty(self._size + n + 5 + 5 * traced)
        at = buffer.ctypes.data
        o = self._offsets
        J = np.empty(self._J)
        kernel = self.kernel
        status = kernel._lib.pincal_kernel_lm(
            kernel._handle, _ptr(theta), _ptr(cols), *self._head, *self._meas[:3], _ptr(packed), _ptr(r0), _ptr(J0),
            int(bool(bounded)),
            _ptr(opts), at + o["residual"], _ptr(J), at + o["e_p"], at + o["e_r"] if "e_r" in o else None,
            at + 8 * self._size, at + 8 * (self._size + n + 5), self._threads,
        )  # fmt: skip
        if status == 3:
            return None
        if status == 1:
            raise ValueError(f"kernel arguments refused: column positions outside 0..{n - 1} or not in theta")
        if status != 0:
            raise RuntimeError(f"pincal kernel failed (status {status})")
        result = buffer[self._size : self._size + n + 5]
        out: dict[str, object] = {
            "x": result[:n].copy(),
            "F": float(result[n]),
            "iterations": int(result[n + 1]),
            "evaluations": int(result[n + 2]),
            "status": int(result[n + 3]),
            "final": bool(result[n + 4]),
            "trace": buffer[self._size + n + 5 :].reshape(traced, 5),
        }
        if out["final"]:
            rows = {name: buffer[a:b].reshape(shape) for name, a, b, shape in self._layout}
            out.update({name: rows[name] for name in ("residual", "e_p", "e_r") if name in rows}, J=J)
        return out


def _rebuild(
    types: np.ndarray, parents: np.ndarray, axes: np.ndarray, nq: int, targets: Targets | None = None
) -> Kernel:
    lib = _library()
    kernel = None if lib is None else Kernel._build(lib, types, parents, axes, nq)
    if kernel is None:
        raise RuntimeError("the compiled kernel is not available in this process: it cannot be copied here")
    if targets is not None:
        kernel.set_targets(targets)
    return kernel
