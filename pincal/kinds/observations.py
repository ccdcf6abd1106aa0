"""Observations of the table kinds: their data, their CSV (long format) and their TOML settings.

One CSV per kind, a row per observation (``docs/formats.md``; DESIGN, "Measurement kinds")::

    config,<joints>,<the kind's id columns>,<the kind's value columns>

e.g. ``points``: ``config,<joints>,marker,x,y,z``. Rows with the same ``config`` label share one
configuration (their joints must agree). A TOML file beside the CSV (same name, ``.toml``) holds
the noise ``sigma`` and what the kind needs besides (:meth:`pincal.kinds.base.TableKind.settings`).
The columns, the settings and the checks of each kind are the kind's (:mod:`pincal.kinds`); what
every table shares is here: labels and configurations, numbers, duplicated rows, joints that
look like degrees and positions that look like millimetres.
"""

from __future__ import annotations

import io
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pincal.exceptions import DataError
from pincal.io.text import CsvWriter, freeze_field, parse_number, read_csv_rows, read_text

# the pose set's rules, for every table
from pincal.kinds.validation import check_numbers, check_table_repeats

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@dataclass(frozen=True)
class KindSettings:
    """What a table kind needs besides its CSV (its TOML): the noise, and the kind's own settings.

    A kind with more to say subclasses this (:class:`pincal.kinds.plane.PlaneSettings`, ...).

    Attributes:
        kind: The kind.
        sigma: Noise of one observation's coordinate [m; px for pixels], > 0.
        source: The TOML read, if any.
    """

    kind: str
    sigma: float
    source: str | None = None


@dataclass(frozen=True, eq=False)
class Observations:
    """Observations of one table kind: configurations and, per row, ids and values.

    Attributes:
        kind: The kind's name.
        joint_names: Joint columns.
        labels: Configuration labels (unique), in first-appearance order.
        q: Joints per configuration, shape ``(n_configs, n_joints)`` [rad or m].
        config: Configuration index of each observation, shape ``(n,)``.
        ids: Per id column of the kind, the id of each observation.
        values: Measured values, shape ``(n, len(value columns))`` [m or px].
        settings: The kind's settings.
        id_columns: The kind's id columns (``marker``, ``plane``, ...).
        value_columns: The kind's value columns (``x, y, z``, ``u, v``, ...).
        source: CSV read, if any.
        lines: File line of each observation (for messages).
    """

    kind: str
    joint_names: tuple[str, ...]
    labels: tuple[str, ...]
    q: np.ndarray
    config: np.ndarray
    ids: tuple[tuple[str, ...], ...]
    values: np.ndarray
    settings: KindSettings
    id_columns: tuple[str, ...]
    value_columns: tuple[str, ...]
    source: str | None = None
    lines: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.config)
        if not self.lines:
            object.__setattr__(self, "lines", tuple(range(2, 2 + n)))
        for name in ("q", "config", "values"):
            freeze_field(self, name)
        if self.values.shape != (n, len(self.value_columns)) or len(self.ids) != len(self.id_columns):
            raise DataError(f"{self.kind} values have shape {self.values.shape}", self.source)

    def __len__(self) -> int:
        return len(self.config)

    def __repr__(self) -> str:
        return f"Observations({self.kind}: {len(self)} rows, {len(self.labels)} configurations, source={self.source!r})"

    @property
    def configurations(self) -> int:
        """Number of configurations."""
        return len(self.labels)

    def column(self, name: str) -> tuple[str, ...]:
        """The ids of id column ``name`` (``marker``, ``plane``, ``camera``, ...)."""
        return self.ids[self.id_columns.index(name)]

    def objects(self, name: str) -> tuple[str, ...]:
        """The distinct ids of column ``name``, in first-appearance order."""
        return tuple(dict.fromkeys(self.column(name)))

    def _with(self, **changes: Any) -> Observations:
        fields = {k: getattr(self, k) for k in self.__dataclass_fields__}
        fields.update(changes)
        return Observations(**fields)

    def reordered(self, joint_names: Sequence[str]) -> Observations:
        """The same observations with the joint columns in the order ``joint_names``."""
        names = tuple(joint_names)
        if sorted(names) != sorted(self.joint_names):
            raise DataError(
                f"joint columns {', '.join(self.joint_names)} do not match the joints {', '.join(names)}", self.source
            )
        idx = [self.joint_names.index(j) for j in names]
        return self._with(joint_names=names, q=self.q[:, idx])

    def of_configurations(self, keep: np.ndarray) -> Observations:
        """The observations of the configurations ``keep`` (indices, in that order)."""
        keep = np.asarray(keep, dtype=int)
        where = np.full(len(self.labels), -1)
        where[keep] = np.arange(keep.size)
        rows = np.flatnonzero(where[self.config] >= 0)
        return self._with(
            labels=tuple(self.labels[i] for i in keep),
            q=self.q[keep],
            config=where[self.config[rows]],
            ids=tuple(tuple(col[i] for i in rows) for col in self.ids),
            values=self.values[rows],
            lines=tuple(self.lines[i] for i in rows),
        )

    def where(self, configuration: int) -> str:
        """A configuration for messages: its label and its first observation's row."""
        first = int(np.flatnonzero(self.config == configuration)[0])
        return f"configuration {self.labels[configuration]!r} (row {self.lines[first]})"


class TableKind(Protocol):
    """What the table reader reads of a kind (:class:`pincal.kinds.base.TableKind` is one)."""

    @property
    def name(self) -> str:  # noqa: D102
        ...

    @property
    def sigma(self) -> float:  # noqa: D102
        ...

    @property
    def id_columns(self) -> tuple[str, ...]:  # noqa: D102
        ...

    @property
    def value_columns(self) -> tuple[str, ...]:  # noqa: D102
        ...

    @property
    def value_units(self) -> Mapping[str, str]:  # noqa: D102
        ...

    @property
    def settings_keys(self) -> frozenset[str]:  # noqa: D102
        ...

    @property
    def needs_settings(self) -> str:  # noqa: D102
        ...

    def settings(self, doc: Mapping[str, Any], base: KindSettings, where: str) -> KindSettings:
        """The kind's settings from a TOML document."""
        ...

    def settings_lines(self, settings: KindSettings) -> list[str]:
        """TOML lines of the kind's own settings."""
        ...

    def check(self, obs: Observations, minimum: bool) -> None:
        """The kind's own checks of a table read."""
        ...


def settings_path(csv_path: str | Path) -> Path:
    """The TOML beside a CSV: same name, ``.toml``."""
    return Path(csv_path).with_suffix(".toml")


# -- settings (TOML) ---------------------------------------------------------------------------


def toml_number(doc: Mapping[str, Any], key: str, where: str, default: float | None = None) -> float:
    """A finite number of a TOML table (``default`` when missing; DataError naming ``where`` otherwise)."""
    if key not in doc:
        if default is None:
            raise DataError(f"{where}: missing {key!r}")
        return default
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise DataError(f"{where}: {key} must be a finite number, got {v!r}")
    return float(v)


def toml_vector(value: object, n: int, what: str) -> tuple[float, ...]:
    """A list of ``n`` numbers of a TOML document (DataError naming ``what`` otherwise)."""
    items = list(value) if isinstance(value, list) else []
    if len(items) != n or not all(not isinstance(x, bool) and isinstance(x, (int, float)) for x in items):
        raise DataError(f"{what} must be a list of {n} numbers, got {value!r}")
    return tuple(float(x) for x in items)


def toml_table(doc: Mapping[str, Any], key: str, where: str, what: str) -> Mapping[str, Any]:
    """The sub-table ``key`` of a TOML document (empty when missing; DataError when not a table)."""
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        raise DataError(f"{where}: [{key}] must be a table of {what}")
    return value


def parse_settings(doc: Mapping[str, Any], kind: TableKind, source: str | None = None) -> KindSettings:
    """Settings of ``kind`` from a TOML document (see ``docs/formats.md``).

    Raises:
        DataError: Unknown keys, a wrong kind, values of the wrong type (each names the file).
    """
    where = source or "settings"
    allowed = {"kind", "sigma", *kind.settings_keys}
    unknown = sorted(set(doc) - allowed)
    if unknown:
        raise DataError(f"{where}: unknown keys {unknown}; allowed: {sorted(allowed)}")
    if doc.get("kind", kind.name) != kind.name:
        raise DataError(f"{where}: settings of kind {doc['kind']!r} for a {kind.name} file")
    sigma = toml_number(doc, "sigma", where, kind.sigma)
    if not sigma > 0:
        raise DataError(f"{where}: sigma must be > 0, got {sigma}")
    return kind.settings(doc, KindSettings(kind.name, sigma, source), where)


def read_settings(path: str | Path, kind: TableKind) -> KindSettings:
    """Read the TOML settings of ``kind`` (its defaults when ``path`` does not exist and the kind allows it).

    Raises:
        DataError: Invalid TOML or settings; a kind that needs a settings file without one.
    """
    path = Path(path)
    if not path.exists():
        if kind.needs_settings:
            raise DataError(f"{kind.name} need their settings ({kind.needs_settings}) in {path}")
        return kind.settings({}, KindSettings(kind.name, kind.sigma), str(path))
    try:
        doc = tomllib.loads(read_text(path, "settings file"))
    except tomllib.TOMLDecodeError as exc:
        raise DataError(f"not valid TOML ({exc})", str(path)) from None
    return parse_settings(doc, kind, str(path))


def settings_toml(settings: KindSettings, kind: TableKind) -> str:
    """The TOML text of settings (what :func:`parse_settings` reads back)."""
    lines = [f'kind = "{settings.kind}"', f"sigma = {settings.sigma!r}", *kind.settings_lines(settings)]
    return "\n".join(lines) + "\n"


def toml_list(values: Sequence[float]) -> str:
    """A TOML list of floats at full precision."""
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


# -- CSV --------------------------------------------------------------------------------------


def _configurations(
    body: list[tuple[int, list[str]]], joint_idx: list[int], joints: list[str], src: str
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Labels, joints per configuration and the configuration of each row (joints must agree)."""
    index: dict[str, int] = {}
    first_line: dict[str, int] = {}
    qs: list[np.ndarray] = []
    config = np.empty(len(body), dtype=int)
    for r, (line, row) in enumerate(body):
        label = row[0].strip()
        if not label:
            raise DataError(f"row {line}, column config: missing configuration label", src)
        q = np.array([parse_number(row[i], line, j, src) for i, j in zip(joint_idx, joints, strict=True)])
        if label not in index:
            index[label] = len(qs)
            first_line[label] = line
            qs.append(q)
        elif not np.array_equal(qs[index[label]], q):
            k = int(np.flatnonzero(qs[index[label]] != q)[0])
            raise DataError(
                f"row {line}, column {joints[k]}: configuration {label} has other joint values than at row "
                f"{first_line[label]} (rows with the same config share one configuration)",
                src,
            )
        config[r] = index[label]
    return tuple(index), np.array(qs).reshape(len(qs), len(joints)), config


def _check_shared(obs: Observations, kind: TableKind) -> None:
    """What every table is checked for, as pose sets are (:mod:`pincal.kinds.validation`).

    Repeated rows (one observation per configuration and object), absurd numbers, millimetres.
    """
    check_table_repeats(obs.labels, obs.q, obs.config, obs.id_columns, obs.ids, obs.values, obs.lines, obs.source)
    first = [obs.lines[int(np.flatnonzero(obs.config == c)[0])] for c in range(len(obs.labels))]
    metres = [k for k, c in enumerate(obs.value_columns) if kind.value_units.get(c) == "m"]
    positions = obs.values[:, metres] if metres else None
    names = [obs.value_columns[k] for k in metres]
    check_numbers(obs.q, obs.joint_names, first, positions, names, obs.lines, obs.source)


def read_table(
    path: str | Path,
    kind: TableKind,
    settings: KindSettings | str | Path | None = None,
    joint_names: Sequence[str] | None = None,
    minimum: bool = True,
) -> Observations:
    """Read a table kind's CSV (and its TOML: given, or beside the CSV).

    Args:
        path: The CSV.
        kind: Its kind.
        settings: Its settings, or the TOML's path; default :func:`settings_path`.
        joint_names: The joints wanted, in this order (default: every other column).
        minimum: Require enough observations of each object to identify it (off for a
            verification set, whose objects the identification knows).

    Raises:
        DataError: Missing ids or joints, a configuration whose joints differ between rows,
            duplicated rows, degrees, millimetres, and the kind's own checks (file, row and
            column named).
    """
    src = str(path)
    rows = read_csv_rows(path, "measurement file", "a header 'config,<joints>,<kind columns>'")
    header = [c.strip() for c in rows[0][1]]
    id_cols, value_cols = kind.id_columns, kind.value_columns
    missing = [c for c in (*id_cols, *value_cols) if c not in header]
    if header[:1] != ["config"] or missing:
        raise DataError(
            f"header {','.join(header)} is not a {kind.name} file (config,<joints>,{','.join(id_cols + value_cols)})",
            src,
        )
    if not isinstance(settings, KindSettings):
        settings = read_settings(settings_path(path) if settings is None else Path(settings), kind)
    joints = [c for c in header[1:] if c not in id_cols + value_cols] if joint_names is None else list(joint_names)
    missing = [j for j in joints if j not in header]
    if missing or not joints:
        raise DataError(
            f"missing joint columns {', '.join(missing) or '(none)'}; the file has {', '.join(header)}", src
        )
    if len(set(header)) != len(header):
        twice = sorted({c for c in header if header.count(c) > 1})
        raise DataError(f"columns {', '.join(twice)} appear twice in the header", src)
    body = rows[1:]
    if not body:
        raise DataError("no observations after the header", src)
    for line, row in body:
        if len(row) != len(header):
            raise DataError(f"row {line} has {len(row)} fields, the header has {len(header)}", src)
    labels, q, config = _configurations(body, [header.index(j) for j in joints], joints, src)
    ids = []
    for col in id_cols:
        k = header.index(col)
        column = tuple(row[k].strip() for _, row in body)
        for (line, _), x in zip(body, column, strict=True):
            if not x:
                raise DataError(f"row {line}, column {col}: missing {col} id", src)
        ids.append(column)
    values = np.array(
        [[parse_number(row[header.index(c)], line, c, src) for c in value_cols] for line, row in body]
    ).reshape(len(body), len(value_cols))
    lines = tuple(line for line, _ in body)
    obs = Observations(
        kind.name, tuple(joints), labels, q, config, tuple(ids), values, settings, id_cols, value_cols, src, lines
    )
    _check_shared(obs, kind)
    kind.check(obs, minimum)
    return obs


def observations_csv(obs: Observations) -> str:
    """The CSV text of observations (full precision)."""
    fh = io.StringIO()
    w = CsvWriter(fh)
    w.writerow(["config", *obs.joint_names, *obs.id_columns, *obs.value_columns])
    for i, c in enumerate(obs.config):
        ids = [col[i] for col in obs.ids]
        w.writerow([obs.labels[c], *(repr(float(v)) for v in obs.q[c]), *ids, *(repr(float(v)) for v in obs.values[i])])
    return fh.getvalue()


def min_per_object(obs: Observations, column: str, need: int) -> None:
    """Raise DataError when an object of id column ``column`` has fewer than ``need`` observations."""
    ids = obs.column(column)
    for obj in dict.fromkeys(ids):
        rows = [obs.lines[i] for i, x in enumerate(ids) if x == obj]
        if len(rows) < need:
            raise DataError(
                f"rows {', '.join(map(str, rows))}, column {column}: {obs.kind} {obj} has {len(rows)} "
                f"observation(s); a {obs.kind} needs at least {need} (configurations spread over it)",
                obs.source,
            )
