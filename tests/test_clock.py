"""Clock synchronisation of encoder and tracker logs (pincal.measurement.sync)."""

from __future__ import annotations

import dataclasses
import json
import logging
import re

import numpy as np
import pytest

import pincal.simulation.testbed as testbed
from pincal.cli import main
from pincal.exceptions import DataError
from pincal.kinds.pose_set import read_pose_set
from pincal.measurement.clock import _pearson_all, _tracker_motion, estimate_lag
from pincal.measurement.config import load_config
from pincal.measurement.encoders import EncoderLog, read_encoder_csv
from pincal.measurement.sync import prepare
from pincal.measurement.tracker import RelativePoses, read_tracker_csv, relative_poses

EPOCH = 1.7e9  # an NDI timespec clock: seconds since 1970


@pytest.fixture(scope="module")
def epoch(tmp_path_factory):
    """Logs whose tracker clock reads 1.7e9 s and whose tracker starts 1.2 s late and stops 1.5 s early."""
    out = tmp_path_factory.mktemp("epoch")
    s = testbed.TestbedSettings(clock_offset=EPOCH, tracker_late=1.2, tracker_early=1.5)
    return out, testbed.simulate(out, seed=3, n_poses=12, n_verify=8, settings=s)


@pytest.fixture(scope="module")
def sim14(tmp_path_factory):
    """The default testbed (small lag, tracker spanning the DAQ log), 14 + 14 poses."""
    out = tmp_path_factory.mktemp("sim14")
    return out, testbed.simulate(out, seed=5, n_poses=14, n_verify=14)


def _logs(out, run, linkage):
    enc = read_encoder_csv(out / run / "encoders.csv", linkage.joint_names)
    return enc, read_tracker_csv(out / run / "tracker.csv")


def _piece(enc: EncoderLog, a: float, b: float) -> EncoderLog:
    """Rows ``[a, b)`` (fractions) of an encoder log, its times unchanged."""
    n = len(enc.time)
    sl = slice(int(a * n), int(b * n))
    return EncoderLog(enc.joints, enc.time[sl], enc.counts[sl], f"{enc.source}[{a}:{b}]")


@pytest.mark.parametrize("run", ["identification", "verification", "base"])
def test_epoch_clock_late_tracker(epoch, run, linkage):
    """A 1.7e9 s tracker clock starting late and stopping early: lag within one tracker period, every window kept."""
    out, rec = epoch
    enc, trk = _logs(out, run, linkage)
    t = trk.track("platform").time - rec["runs"][run]["lag_s"]  # on the DAQ clock
    assert trk.track("platform").time[0] > EPOCH and t[0] > enc.time[0] + 1.0 and t[-1] < enc.time[-1] - 1.0
    prep = prepare(enc, trk, load_config(out / "config.toml"), linkage.joint_names)
    true = rec["runs"][run]["lag_s"]
    assert abs(prep.lag - true) < 1.0 / rec["tracker_rate_hz"], prep.lag - true
    assert len(prep.poses) == len(rec["runs"][run]["targets_q"])
    assert all(w.kept for w in prep.windows)
    assert not prep.lag_given and prep.sync.encoder_windows[0] == prep.sync.encoder_windows[1] > 0


def test_epoch_clock_through_the_cli(epoch, tmp_path, capsys):
    """``pincal prepare`` on the 1.7e9 s logs exits 0, writes every pose and says the lag was estimated."""
    out, rec = epoch
    target = tmp_path / "poses.csv"
    run = out / "identification"
    args = ["prepare", "--encoders", str(run / "encoders.csv"), "--tracker", str(run / "tracker.csv")]
    assert main([*args, "--config", str(out / "config.toml"), "-o", str(target)]) == 0
    text = capsys.readouterr().out
    assert "(estimated; correlation" in text and "static windows matched: encoder 12/12" in text
    assert len(read_pose_set(target)) == 12
    lag = rec["runs"]["identification"]["lag_s"]
    assert main([*args, "--config", str(out / "config.toml"), "-o", str(target), "--lag", repr(lag)]) == 0
    text = capsys.readouterr().out
    assert f"lag (tracker - DAQ clock) {lag:+.4f} s (given;" in text and "estimated" not in text


def test_epoch_offset_costs_no_precision(sim14, linkage):
    """Adding 1.7e9 s to the tracker clock adds exactly 1.7e9 s to the lag (each log is gridded from its own start)."""
    out, _ = sim14
    enc, trk = _logs(out, "identification", linkage)
    cfg = load_config(out / "config.toml")
    q = enc.angles(cfg.encoders)
    rel = relative_poses(trk)
    shifted = RelativePoses(rel.time + EPOCH, rel.rotation, rel.position, rel.counts)
    a = estimate_lag(enc.time, q, enc.counts, rel, cfg.prepare)
    b = estimate_lag(enc.time, q, enc.counts, shifted, cfg.prepare)
    assert abs((b.lag - EPOCH) - a.lag) < 1e-6
    assert a.encoder_windows == b.encoder_windows and a.correlation == pytest.approx(b.correlation, abs=1e-6)


@pytest.mark.parametrize("run", ["identification", "verification"])
@pytest.mark.parametrize("drop", [0.2, 0.25, 0.3])
def test_truncated_encoder_log_gets_the_lag(sim14, run, drop, linkage):
    """An encoder log missing its first 20-30 % of rows gets the lag within one period and keeps every window."""
    out, rec = sim14
    enc, trk = _logs(out, run, linkage)
    prep = prepare(_piece(enc, drop, 1.0), trk, load_config(out / "config.toml"), linkage.joint_names)
    assert abs(prep.lag - rec["runs"][run]["lag_s"]) < 1.0 / rec["tracker_rate_hz"]
    assert prep.windows and all(w.kept for w in prep.windows)


# Short pieces of a log fit several places of the other: each must be refused or synchronised
# right, never paired with another pose's measurement. Before the window check, the last 30 % of
# this verification log gave +5.810 s instead of +0.207 s at correlation 0.93, exit 0.
PIECES = [("verification", 0.7, 1.0), ("verification", 0.9, 1.0), ("identification", 0.4, 0.6)]
PIECES += [("identification", 0.9, 1.0), ("base", 0.0, 0.3), ("base", 0.7, 1.0), ("base", 0.4, 0.6)]


@pytest.mark.parametrize("run,a,b", PIECES)
def test_short_pieces_are_refused_or_right(sim14, run, a, b, linkage):
    """A short encoder log is either synchronised within one tracker period or refused, naming both files."""
    out, rec = sim14
    enc, trk = _logs(out, run, linkage)
    piece = _piece(enc, a, b)
    try:
        prep = prepare(piece, trk, load_config(out / "config.toml"), linkage.joint_names)
    except DataError as exc:
        msg = str(exc)
        assert f"could not synchronise {piece.source} with {trk.source}" in msg
        assert "ambiguous clock lag" in msg or "fewer than the 3 needed" in msg or "no clock lag" in msg
        assert "correlation" in msg and "--lag" in msg
        return
    assert abs(prep.lag - rec["runs"][run]["lag_s"]) < 1.0 / rec["tracker_rate_hz"]


def test_ambiguous_piece_is_refused_with_the_figures(sim14, linkage):
    """The last 30 % of the verification log (the case that fooled the old estimate) is refused as ambiguous."""
    out, _ = sim14
    enc, trk = _logs(out, "verification", linkage)
    ambiguous = r"ambiguous clock lag: \+0\.2\d\d s \(correlation 0\.\d\d\) and [-+]\d+\.\d+ s"
    with pytest.raises(DataError, match=ambiguous):
        prepare(_piece(enc, 0.7, 1.0), trk, load_config(out / "config.toml"), linkage.joint_names)


def test_given_lag_checked_and_reported(sim14, linkage, caplog):
    """A given lag is used as is, reported as given, checked on the windows; a wrong one warns, naming a window."""
    out, rec = sim14
    enc, trk = _logs(out, "identification", linkage)
    cfg = load_config(out / "config.toml")
    lag = rec["runs"]["identification"]["lag_s"]
    prep = prepare(enc, trk, cfg, linkage.joint_names, lag=lag)
    assert prep.lag == lag and prep.lag_given and prep.sync.given
    (ma, ca), (mb, cb) = prep.sync.encoder_windows, prep.sync.tracker_windows
    assert ma == ca == 14 and mb == cb > 0
    assert "(given; correlation" in prep.summary() and "estimated" not in prep.summary()
    with caplog.at_level(logging.WARNING, logger="pincal"):
        wrong = prepare(enc, trk, cfg, linkage.joint_names, lag=lag + 0.5)
    assert re.search(r"given lag \+\d\.\d+ s: the tracker saw motion in encoder window", caplog.text)
    assert wrong.sync.notes and "  warning: given lag" in wrong.summary()


def test_max_lag_bound_still_refuses(epoch, linkage):
    """With the optional bound max_lag_s, logs 1.7e9 s apart do not overlap, and the message says so."""
    out, _ = epoch
    enc, trk = _logs(out, "base", linkage)
    cfg = load_config(out / "config.toml")
    assert cfg.prepare.max_lag_s == float("inf")  # the default: unbounded
    bounded = dataclasses.replace(cfg, prepare=dataclasses.replace(cfg.prepare, max_lag_s=10.0))
    with pytest.raises(DataError, match=r"do not overlap in time, even allowing a clock lag of \+-10\.0 s"):
        prepare(enc, trk, bounded, linkage.joint_names)


def test_logs_without_motion_are_refused(sim14, linkage):
    """Joints that never move give no timing to align: refused, not a lag at a random peak."""
    out, _ = sim14
    enc, trk = _logs(out, "identification", linkage)
    still = EncoderLog(enc.joints, enc.time, np.repeat(enc.counts[:1], len(enc.time), axis=0), "still.csv")
    with pytest.raises(DataError, match="the joints never move"):
        prepare(still, trk, load_config(out / "config.toml"), linkage.joint_names)


def test_tracker_static_windows_lie_in_the_dwells(sim14):
    """The tracker's own static windows, mapped by the true lag, lie inside the simulated dwells, one per dwell."""
    out, rec = sim14
    run = rec["runs"]["identification"]
    s = load_config(out / "config.toml").prepare
    rel = relative_poses(read_tracker_csv(out / "identification" / "tracker.csv"))
    trk = _tracker_motion(rel, s.min_dwell_s, s.trim_s)
    dwells = np.array(run["static_windows_s"])
    hits = []
    for start, end in trk.windows:
        a, b = start - run["lag_s"], end - run["lag_s"]
        inside = np.flatnonzero((dwells[:, 0] <= a) & (b <= dwells[:, 1]))
        assert inside.size == 1, (a, b)
        hits.append(int(inside[0]))
    assert len(set(hits)) == len(hits) >= len(dwells) - 1


def test_pearson_over_the_overlap_matches_corrcoef():
    """The FFT correlation at every shift equals numpy's Pearson correlation of the overlapping parts."""
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=40), rng.normal(size=55)
    y[10:30] += 3 * x[5:25]
    shifts, n, r = _pearson_all(x, y)
    for k in [0, 3, 20, 45, 60, len(shifts) - 3]:
        s = int(shifts[k])
        lo, hi = max(0, -s), min(len(x), len(y) - s)
        assert n[k] == hi - lo
        if hi - lo >= 3:
            expected = np.corrcoef(x[lo:hi], y[lo + s : hi + s])[0, 1]
            assert r[k] == pytest.approx(expected, abs=1e-9)
    assert shifts[int(np.argmax(np.where(n >= 15, r, -1)))] == 5


def test_lag_report_is_finite_plain_data(epoch, linkage):
    """An estimated lag's report has finite figures (no nan in the summary) and is plain data."""
    out, _ = epoch
    enc, trk = _logs(out, "verification", linkage)
    prep = prepare(enc, trk, load_config(out / "config.toml"), linkage.joint_names)
    s = prep.sync
    assert np.isfinite([s.correlation, s.second_correlation, s.second_lag, s.overlap_s, s.peak_ratio]).all()
    assert 0.9 < s.overlap_fraction <= 1.0 and s.correlation > 0.9 and s.peak_ratio > 1.0
    assert "nan" not in prep.summary()
    json.dumps(dataclasses.asdict(s))  # plain data
