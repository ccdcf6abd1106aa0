"""A calibration's notes for people: each distinct problem once, counted, with where the details are.

The calibration keeps one note per fixed parameter, per bound hit, per released group
(:attr:`pincal.calibration.results.CalibrationResult.warnings`, the result JSON's ``warnings``):
that is the record. People read the grouped lines made here: on the console (one WARNING on the
``pincal`` logger per kind of problem, the single notes at DEBUG), in the tables and in the
report. RViz and MoveIt do the same with their status panels: one line per problem, a count, the
details one click away.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from pincal.model.parameters import Kind, ParameterSet

#: Where the details of a grouped note are (console, report).
DETAILS = "details: --verbose, the report's Identifiability section"

#: Notes whose kind of problem :func:`grouped_notes` summarises (the rest are shown as they are).
_DETAIL_NOTES = (
    re.compile(r"^fixed \S+ at its nominal value: not identifiable"),
    re.compile(r"^\S+ ended at a bound: "),
    re.compile(r"^\S+ is 0: the joint is rigid"),
    re.compile(r"^released \S"),
)


def _partner_kind(group: Sequence[str], parameters: ParameterSet) -> str:
    """What the fixed parameter ``group[0]`` trades off with: joint, base or tool, object, nothing."""
    if len(group) == 1:
        return "unseen"
    first = parameters[group[0]]
    kinds = {parameters[n].kind for n in group[1:] if n in parameters.names}
    owners = {parameters[n].owner for n in group[1:] if n in parameters.names}
    if Kind.NUISANCE in kinds or first.kind == Kind.NUISANCE:
        return "object"
    if kinds & {Kind.BASE, Kind.TOOL} or first.kind in (Kind.BASE, Kind.TOOL):
        return "frame"
    if owners == {first.owner}:
        return "own"
    return "joint"


_PARTNERS = {
    "joint": "with a neighbouring joint's parameters",
    "own": "with the same joint's other parameters",
    "frame": "with the base or tool frame",
    "object": "with a measured object (plane, marker, camera)",
    "unseen": "not seen by the data at all",
}


def _expected(parameters: ParameterSet, fixed: Sequence[str]) -> str:
    """Why such parameters are expected not to be identifiable, from what they are."""
    kinds = {parameters[n].kind for n in fixed}
    if Kind.PLACEMENT in kinds:
        return (
            "expected with 6-D joint placements: a revolute joint's rotation about its axis and "
            "translation along it overlap with its neighbours' and the base and tool frames"
        )
    if kinds <= {Kind.OFFSET, Kind.BASE, Kind.TOOL}:
        return "expected where a joint turns about the same axis as the base or tool frame"
    return "expected where two parameters move the measured frame the same way"


def fixed_note(groups: Sequence[Sequence[str]], parameters: ParameterSet) -> str:
    """One line for every parameter fixed as not identifiable (``groups``: their dependent groups).

    ``24 parameters fixed at their nominal values: not identifiable from these data (expected
    with 6-D joint placements: ...; 17 trade off with a neighbouring joint's parameters, 7 with
    the base or tool frame); details: ...``.
    """
    counts: dict[str, int] = {}
    for g in groups:
        k = _partner_kind(g, parameters)
        counts[k] = counts.get(k, 0) + 1
    n = len(groups)
    parts: list[str] = []
    for k, c in sorted(counts.items(), key=lambda kc: -kc[1]):
        verb = "trade off " if not parts and k != "unseen" else ""
        parts.append(f"{c} {verb}{_PARTNERS[k]}")
    what = "parameter" if n == 1 else "parameters"
    if n <= 4:
        what += f" ({', '.join(g[0] for g in groups)})"
    return (
        f"{n} {what} fixed at their nominal values: not identifiable from these data "
        f"({_expected(parameters, [g[0] for g in groups])}; {', '.join(parts)}); {DETAILS}"
    )


def rigid_compliances(parameters: ParameterSet, values: Any, names: Sequence[str]) -> tuple[str, ...]:
    """The ``names`` (bound hits) that are joint compliances at 0: rigid joints, not a model's trouble."""
    out = []
    for name in names:
        p = parameters[name]
        if p.kind.value == "compliance" and p.lower == 0.0 and float(values[parameters.index(name)]) <= 0.0:
            out.append(name)
    return tuple(out)


def rigid_note(names: Sequence[str]) -> str:
    """One line for the joint compliances that came out 0."""
    joints = ", ".join(n.rsplit(".", 1)[0] for n in names)
    n = len(names)
    return (
        f"{n} joint {'compliance is' if n == 1 else 'compliances are'} 0 ({joints}): rigid as far as these data "
        "tell (a compliance is 1 / a stiffness, never below 0)"
    )


def bound_note(names: Sequence[str]) -> str:
    """One line for the parameters that ended at a bound."""
    shown = ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")
    n = len(names)
    return (
        f"{n} {'parameter' if n == 1 else 'parameters'} ended at a bound ({shown}): bound-limited estimates, "
        "the model or the bounds may be wrong (the parameter table flags them AT-BOUND)"
    )


def is_detail(note: str) -> bool:
    """Whether ``note`` is one of the single notes that :func:`grouped_notes` summarises."""
    return any(p.match(note) for p in _DETAIL_NOTES)


def grouped_notes(
    warnings: Sequence[str],
    groups: Sequence[Sequence[str]],
    parameters: ParameterSet,
    released: Sequence[str] = (),
    at_bound: Sequence[str] = (),
    rigid: Sequence[str] = (),
) -> list[str]:
    """The notes of a calibration, each distinct problem once.

    Args:
        warnings: The calibration's single notes (:attr:`CalibrationResult.warnings`).
        groups: The dependent groups (first member fixed).
        parameters: The parameter set.
        released: Fixed members released again.
        at_bound: Parameters that ended at a bound.
        rigid: Those of them that are joint compliances at 0 (:func:`rigid_compliances`).

    Returns:
        One line for the fixed parameters, one for the released ones, one for the bound hits,
        then every other note as it is (in order, each once).
    """
    out = []
    fixed = [g for g in groups if g[0] not in released]
    if fixed:
        out.append(fixed_note(fixed, parameters))
    if released:
        n = len(released)
        out.append(
            f"{n} fixed {'parameter' if n == 1 else 'parameters'} released again ({', '.join(released)}): with "
            "it fixed a partner hit a bound; its dependent group is solved by minimum-norm steps (no individual std)"
        )
    hits = [n for n in at_bound if n not in rigid]
    if hits:
        out.append(bound_note(hits))
    if rigid:
        out.append(rigid_note(rigid))
    for w in dict.fromkeys(warnings):
        if not is_detail(w):
            out.append(w)
    return out


def by_owner(names: Sequence[str], parameters: ParameterSet) -> list[str]:
    """Parameter names grouped by what they belong to: ``arm_1_joint: x, y, z, rz``, ``base: X, Y``."""
    owners: dict[str, list[str]] = {}
    for n in names:
        p = parameters[n]
        if p.kind == Kind.BASE:
            key, short = "base frame", n
        elif p.kind == Kind.TOOL:
            key, short = "tool", n.split(".", 1)[-1]
        else:
            key = p.owner or p.kind.value
            short = n[len(key) + 1 :] if n.startswith(key + ".") else n
        owners.setdefault(key, []).append(short)
    return [f"{k}: {', '.join(v)}" for k, v in owners.items()]
