"""Short representations of pincal's objects, for the console and notebooks.

A dataclass's default repr prints every array in full (a 60,000-pose error set is megabytes of
text in a notebook cell). :func:`short_repr` prints each field briefly: arrays as their shape,
long sequences and mappings as their length, nested objects by their own (short) repr cut to a
line. :func:`html_repr` is what Jupyter shows: the object's ``summary()`` when it has one, else its
short repr. Assign them in a class body (``__repr__ = short_repr``; ``_repr_html_ = html_repr``).
"""

from __future__ import annotations

import dataclasses
import html

import numpy as np

#: Longest text of one field in a short repr.
FIELD_CHARS = 60


def _brief(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"array{tuple(value.shape)}" if value.size > 6 else np.array2string(value, precision=4, separator=", ")
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)) and len(value) > 6:
        return f"<{len(value)} items>"
    if isinstance(value, dict) and len(value) > 6:
        return f"<{len(value)} entries>"
    text = repr(value)
    return text if len(text) <= FIELD_CHARS else text[: FIELD_CHARS - 3] + "..."


def short_repr(self: object) -> str:
    """``Name(field=brief, ...)`` of a dataclass: arrays by their shape, long collections by their length."""
    if not dataclasses.is_dataclass(self):
        return object.__repr__(self)
    parts = [f"{f.name}={_brief(getattr(self, f.name))}" for f in dataclasses.fields(self) if f.repr]
    return f"{type(self).__name__}({', '.join(parts)})"


def html_repr(self: object) -> str:
    """Jupyter's view: ``summary()`` when the object has one, else the short repr, as preformatted text."""
    summary = getattr(self, "summary", None)
    text = summary() if callable(summary) else repr(self)
    return f"<pre>{html.escape(str(text))}</pre>"
