"""Marker tools and the NDI design rules."""

from __future__ import annotations

import numpy as np
import pytest

from pincal.exceptions import DataError
from pincal.measurement.tools import PLATFORM_TOOL, REFERENCE_TOOL, MarkerTool


def test_paper_tools_follow_ndi_rules():
    """Both of the paper's tools satisfy the NDI design rules."""
    assert PLATFORM_TOOL.violations() == []
    assert REFERENCE_TOOL.violations() == []


def test_ndi_rule_messages():
    """A broken rule names the markers and the rule."""
    close = MarkerTool("t", ("A", "B", "C"), np.array([[0, 0, 0], [0.03, 0, 0], [0, 0.2, 0]]))
    with pytest.raises(DataError, match="markers A-B are 30.0 mm apart; every pair must be at least 50 mm"):
        close.validate()
    iso = MarkerTool("t", ("A", "B", "C"), np.array([[0, 0, 0], [0.1, 0, 0], [0.05, 0.0866, 0]]))
    assert any("differ by" in v and "at least 5 mm" in v for v in iso.violations())
    two = MarkerTool("t", ("A", "B"), np.array([[0, 0, 0], [0.1, 0, 0]]))
    assert "at least 3" in two.violations()[0]
