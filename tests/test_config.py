"""Measurement configuration: encoders (eqs. 8-11) and the TOML file."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pincal.exceptions import DataError
from pincal.measurement.config import EncoderConfig, load_config


def test_paper_encoder_figures():
    """Resolutions of section 2: 268,000 ppr (j1, j2), 6,400 and 797.6 counts/rev (j4, j5)."""
    cfg = load_config()
    assert cfg.encoders["j1"].pulses_per_rev == pytest.approx(268_000)
    assert cfg.encoders["j2"].pulses_per_rev == pytest.approx(268_000)
    assert cfg.encoders["j4"].counts_per_rev == pytest.approx(6400)
    assert cfg.encoders["j5"].counts_per_rev == pytest.approx(797.6)


def test_eqs_8_to_11():
    """Counts to radians follow eqs. (8)-(11) with the corrections (4 x 500 x 134 x 4; 1.6:1)."""
    cfg = load_config()
    eta = 12345
    assert cfg.encoders["j1"].to_radians(eta) == pytest.approx(2 * math.pi / (4 * 500 * 134 * 4) * eta)
    assert cfg.encoders["j2"].to_radians(eta) == pytest.approx(-2 * math.pi / (4 * 500 * 134 * 4) * eta)
    assert cfg.encoders["j4"].to_radians(eta) == pytest.approx(2 * math.pi / (4 * 1000 * 1.6) * eta)
    assert cfg.encoders["j5"].to_radians(eta) == pytest.approx(-2 * math.pi / (4 * 200 * 0.997) * eta)


def test_counts_round_trip():
    """Angles survive counts to within half a count."""
    e = EncoderConfig("j5", 200, 4, 1.0, 0.997, -1, 17)
    angles = np.linspace(-1.7, 1.7, 101)
    back = e.to_radians(e.to_counts(angles))
    assert np.all(np.abs(back - angles) <= 0.5 * 2 * math.pi / e.counts_per_rev + 1e-12)


def test_config_errors(tmp_path):
    """Bad configurations name the joint and the key."""
    p = tmp_path / "c.toml"
    p.write_text("[encoders.j1]\nquadrature = 4\n[tools.t]\nmarkers = { A = [0, 0, 0] }\n")
    with pytest.raises(DataError, match="encoders.j1: 'lines' is required"):
        load_config(p)
    p.write_text("[encoders.j1]\nlines = 500\nsign = 2\n[tools.t]\nmarkers = { A = [0, 0, 0] }\n")
    with pytest.raises(DataError, match="encoder j1: sign must be 1 or -1"):
        load_config(p)
    with pytest.raises(DataError, match="configuration file not found"):
        load_config(tmp_path / "none.toml")
