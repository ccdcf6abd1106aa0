"""Sizes with bounds (issue 25, item 5): a maximum for every size option, long work says its cost first.

What the free memory cannot hold is refused naming the options instead of ending as ``MemoryError``.
"""

from __future__ import annotations

import logging

import pytest

from pincal.cli import main
from pincal.design.plan import design_cost
from pincal.exceptions import UsageError
from pincal.io import budget
from pincal.io.budget import Estimate, announce, human_bytes, human_seconds
from pincal.simulation.testbed import raw_log_cost


@pytest.mark.parametrize(
    "args,message",
    [
        (
            ["design", "--candidates", "1e8", "--select", "5", "-o", "p.csv"],
            r"100,000,000 is above the maximum 1,000,000",
        ),
        (["design", "--candidates", "1000001", "--select", "5", "-o", "p.csv"], r"above the maximum 1,000,000 \(on"),
        (["design", "--candidates", "2.5", "--select", "5", "-o", "p.csv"], r"'2.5' is not a whole number"),
        (["design", "--select", "10001", "-o", "p.csv"], r"10,001 is above the maximum 10,000"),
        (["design", "--select", "5", "--samples", "2e6", "-o", "p.csv"], r"--samples: 2,000,000 is above"),
        (["design", "--select", "5", "--random", "1e5", "-o", "p.csv"], r"--random: 100,000 is above the maximum"),
        (
            ["simulate", "--out", "s", "--poses", "1e6"],
            r"--poses: 1,000,000 is above the maximum 100,000 \(the linkage",
        ),
        (["simulate", "--out", "s", "--verify", "100001"], r"--verify: 100,001 is above the maximum 100,000"),
        (["demo", "--out", "d", "--poses", "1e9"], r"--poses: 1,000,000,000 is above the maximum"),
        (["compensate", "r.json", "--joints", "c.csv", "-o", "o.csv", "--max-iterations", "1e6"], r"above the maximum"),
    ],
)
def test_a_size_beyond_its_maximum_is_a_usage_error(tmp_path, monkeypatch, capsys, args, message):
    """A size above its documented maximum exits 2 at once, with one line naming the option and the maximum."""
    import re

    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0]), err
    assert list(tmp_path.iterdir()) == []


def test_the_maximum_is_in_the_help(capsys):
    """--help states each size option's maximum and what the linkage's design takes there (design_cost's figures)."""
    from pincal.io.budget import human_bytes, human_seconds
    from pincal.model.presets import make_preset
    from pincal.model.robot import load_linkage

    with pytest.raises(SystemExit):
        main(["design", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    free = len(make_preset("paper", load_linkage()).free_names)
    cost = design_cost(1_000_000, 1000, 6, free, 10)
    said = f"at most 1,000,000: on the linkage about {human_seconds(cost.seconds)} and {human_bytes(cost.memory)}"
    for bound in (said, "at most 10,000"):
        assert bound in text


def test_design_cost_bounds_the_measured_designs():
    """design_cost is 1-2.5 times the designs measured on the 2-core machine (docs/benchmarks.md, section 11).

    (candidates, samples, rows, free parameters, chosen) and the seconds measured, whole commands:
    the linkage's paper preset and the UR5's placements.
    """
    measured = [
        ((2000, 1000, 6, 20, 10), 1.01),
        ((8000, 1000, 6, 20, 10), 1.69),
        ((100_000, 1000, 6, 20, 10), 28.2),
        ((2000, 1000, 6, 20, 100), 2.23),
        ((2000, 1000, 6, 48, 10), 1.36),
        ((20_000, 1000, 6, 48, 30), 10.34),
    ]
    for sizes, seconds in measured:
        assert seconds * 0.99 <= design_cost(*sizes).seconds <= 2.5 * seconds, sizes
    assert design_cost(20_000, 0, 6, 18).memory == pytest.approx(2 * design_cost(10_000, 0, 6, 18).memory)
    assert raw_log_cost(1000, 0).seconds == pytest.approx(57, rel=0.02)
    from pincal.simulation.experiment import SimulationOptions, experiment_cost

    for n, verify, seconds in ((100_000, 49, 8.84), (20_000, 49, 2.30), (2000, 10, 0.74)):  # ur5, panda, ur5
        assert seconds * 0.99 <= experiment_cost(SimulationOptions("pose", n, verify)).seconds + 0.5 <= 2.5 * seconds


def test_human_figures():
    """Times and sizes for people."""
    assert (human_seconds(40), human_seconds(600), human_seconds(5 * 3600)) == ("40 s", "10 min", "5 h")
    assert (human_bytes(3.5e9), human_bytes(81e6), human_bytes(12e3), human_bytes(5)) == (
        "3.5 GB",
        "81 MB",
        "12 kB",
        "5 B",
    )


def test_announce_says_long_work_and_refuses_what_memory_cannot_hold(monkeypatch, caplog):
    """Long work is said before it starts; more memory than is free is a UsageError naming the options."""
    monkeypatch.setattr(budget, "available_memory", lambda: 2 * 10**9)
    with caplog.at_level(logging.INFO, logger="pincal"):
        announce("design: 9 candidates", Estimate(5.0, 1e6), "--candidates")
        assert caplog.text == ""  # short and small: nothing said
        announce("design: 99 candidates", Estimate(120.0, 1e6), "--candidates")
    assert "design: 99 candidates: about 2 min, 1 MB of memory (Ctrl-C stops it" in caplog.text
    with pytest.raises(UsageError, match=r"needs about 1 s, 3 GB of memory, and this machine has 2 GB .*\(--cand"):
        announce("design: 999 candidates", Estimate(1.0, 3e9), "--candidates")


def test_a_design_beyond_the_free_memory_is_refused_before_drawing(tmp_path, monkeypatch, capsys):
    """Design --candidates N whose estimate exceeds the free memory: exit 2 before any candidate is drawn."""
    import importlib

    plan = importlib.import_module("pincal.design.plan")
    monkeypatch.setattr(budget, "available_memory", lambda: 50 * 10**6)
    monkeypatch.setattr(plan, "draw_candidates", lambda *a, **k: pytest.fail("drew candidates"))
    monkeypatch.chdir(tmp_path)
    assert main(["design", "--candidates", "500000", "--select", "5", "-o", "p.csv"]) == 2
    err = capsys.readouterr().err
    assert "design: 500,000 candidates, 1,000 workspace samples needs about" in err
    assert "ask for less (--candidates, --samples)" in err
    assert list(tmp_path.iterdir()) == []


def test_a_memory_error_is_a_clear_error(monkeypatch, tmp_path, capsys):
    """A MemoryError the estimates missed ends as one line saying so, status 1, not an internal error."""
    import importlib

    plan = importlib.import_module("pincal.design.plan")

    def boom(*a, **k):
        raise MemoryError

    monkeypatch.setattr(plan, "design_space", boom)
    monkeypatch.chdir(tmp_path)
    assert main(["design", "--candidates", "50", "--select", "5", "-o", "p.csv"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pincal: error: out of memory:") and "internal" not in err[0]
    assert list(tmp_path.iterdir()) == []
