"""Experiment design: criteria and their updates, the search, validity of the chosen set, the command."""

from __future__ import annotations

import json
import math

import numpy as np
import pinocchio as pin
import pytest
from conftest import assert_close

from pincal import design as dz
from pincal.cli import main
from pincal.exceptions import DataError, UsageError
from pincal.measurement.config import TrackerVolume, load_config
from pincal.model.configurations import CollisionChecker, ConfigurationSet, configurations_csv, read_configurations


def _space(robot, preset, kind, n=200, seed=0, keep=None, checker=None):
    model = dz.design_model(robot, preset, dz.measurement_kind(kind))
    rng = np.random.default_rng(seed)
    candidates = dz.draw_candidates(dz.Validity(robot, checker), n, rng)
    work = robot.random_configuration(rng, size=150)
    return dz.design_space(model, dz.measurement_kind(kind), candidates, work, keep)


@pytest.fixture(scope="module")
def linkage_space(linkage):
    return _space(linkage, "paper", "pose")


@pytest.fixture(scope="module")
def ur5_space(ur5):
    return _space(ur5, "placements", "point", n=250, seed=1)


@pytest.mark.parametrize("criterion", dz.CRITERIA)
def test_gains_are_the_criterion_of_the_updated_information(linkage_space, criterion):
    """The rank-r (Woodbury) gains equal the criterion of M + J_i^T J_i computed directly."""
    s = linkage_space
    M = s.information(np.arange(8)) + 1e-6 * np.eye(s.p)
    J = s.jacobians[10:20]
    direct = [dz.objective(criterion, M + Ji.T @ Ji, s) for Ji in J]
    assert_close(dz.gains(criterion, M, J, s), direct, rtol=1e-8, atol=1e-10, what=criterion)


@pytest.mark.parametrize("criterion", dz.CRITERIA)
def test_the_criterion_never_decreases_through_the_exchange(linkage_space, ur5_space, criterion):
    """Each accepted exchange step raises the criterion (history non-decreasing), on two problems."""
    for space, k in ((linkage_space, 6), (ur5_space, 16)):
        sel = dz.select(space, k, criterion)
        assert len(sel.indices) == k == len(set(sel.indices.tolist()))
        assert np.all(np.diff(sel.history) >= 0), sel.history
        ridge = dz.search_ridge(space) * np.eye(space.p)
        assert_close(sel.history[-1], dz.objective(criterion, space.information(sel.indices) + ridge, space), rtol=1e-9)


@pytest.mark.parametrize("which", ["linkage paper", "ur5 placements"])
@pytest.mark.parametrize("criterion", dz.CRITERIA)
def test_designed_sets_beat_random_sets_on_the_criterion(linkage_space, ur5_space, which, criterion):
    """The designed set beats each of 20 uniform random sets of the same size on its own criterion."""
    space, k = (linkage_space, 10) if which == "linkage paper" else (ur5_space, 20)
    sel = dz.select(space, k, criterion)
    best = dz.quality(space, sel.indices).objective[criterion]
    others = [
        dz.quality(space, idx).objective[criterion] for idx in dz.random_sets(space, k, np.random.default_rng(5), 20)
    ]
    assert best > max(others), (best, max(others))


def test_relaxation_bounds_every_set(linkage_space):
    """No set of K configurations has a log det above the relaxation bound; the search comes within 10 %."""
    sel = dz.select(linkage_space, 10, "D")
    d = dz.quality(linkage_space, sel.indices).objective["D"]
    assert sel.bound is not None and d <= sel.bound
    assert math.exp((d - sel.bound) / linkage_space.p) > 0.9
    for idx in dz.random_sets(linkage_space, 10, np.random.default_rng(2), 10):
        assert dz.quality(linkage_space, idx).objective["D"] <= sel.bound


def test_sizes_that_cannot_work_are_refused(linkage_space, ur5_space):
    """More configurations than candidates, or too few rows for the identifiable parameters: clear errors."""
    with pytest.raises(UsageError, match="choose between 1 and the 200 candidates"):
        dz.select(linkage_space, 201)
    with pytest.raises(
        UsageError, match=r"2 configurations give 12 rows, fewer than the 18 identifiable parameters; select at least 3"
    ):
        dz.select(linkage_space, 2)
    with pytest.raises(UsageError, match=f"fewer than the {ur5_space.p} identifiable parameters; select at least 9"):
        dz.select(ur5_space, 8)
    with pytest.raises(UsageError, match="unknown criterion 'X': expected one of D, A, E, I, G"):
        dz.select(linkage_space, 5, "X")
    with pytest.raises(UsageError, match="unknown measurement kind 'laser': expected one of pose, point, points"):
        dz.measurement_kind("laser")
    with pytest.raises(UsageError, match="did you mean plane"):
        dz.measurement_kind("plnae")
    with pytest.raises(UsageError, match="kind plane cannot be designed for: its rows depend on its objects"):
        dz.measurement_kind("plane").design_block(None, np.zeros((1, 6)))


def test_too_few_rows_for_the_free_parameters_is_a_warning(ur5_space, caplog):
    """Enough rows for the identifiable parameters but not for calibrate's free ones: a warning with the count."""
    with caplog.at_level("WARNING", logger="pincal"):
        design = dz.plan(ur5_space, 9, draws=2)
    assert len(design.configurations) == 9
    assert "27 rows are fewer than the 45 free parameters of the preset" in caplog.text
    assert "select at least 15 configurations" in caplog.text


def test_kept_configurations_count_and_are_never_returned(linkage):
    """With kept configurations, fewer new ones suffice, and a candidate equal to a kept one is not offered."""
    model = dz.design_model(linkage, "paper", dz.measurement_kind("pose"))
    rng = np.random.default_rng(3)
    pool = ConfigurationSet.of(linkage.joint_names, linkage.random_configuration(rng, size=120))
    keep = pool.subset(np.arange(0, 120, 12))  # 10 of the candidates are already measured
    left = dz.exclude_kept(pool, keep)
    assert len(left) == 110
    space = dz.design_space(model, dz.measurement_kind("pose"), left, linkage.random_configuration(rng, size=100), keep)
    assert space.kept == 10 and space.kept_rows == 60
    sel = dz.select(space, 1, "D")  # 1 configuration + 10 kept identify everything
    chosen = space.candidates.q[sel.indices]
    assert np.abs(chosen[:, None, :] - keep.q[None]).max(axis=2).min() > 1e-9
    assert sel.bound is None


def test_path_ordering():
    """The order is a permutation, starts nearest to ``start``, and sorts points on a line."""
    rng = np.random.default_rng(0)
    line = np.linspace(0, 1, 12)[:, None] * np.array([[1.0, 2.0]])
    shuffled = rng.permutation(12)
    order = dz.order_path(line[shuffled], start=np.zeros(2))
    assert_close(dz.path_length(line[shuffled][order]), 2.0, atol=1e-12)
    q = rng.uniform(-2, 2, size=(40, 5))
    order = dz.order_path(q, start=q[7] + 1e-3)
    assert sorted(order.tolist()) == list(range(40)) and order[0] == 7
    assert dz.path_length(q[order]) < 0.6 * dz.path_length(q)


def test_tracker_volume_geometry(tmp_path):
    """Points in front of the tracker within the pyramid are inside; behind, too far or aside are not."""
    v = TrackerVolume(pin.SE3.Identity(), 1.0, 2.0, 0.3, 0.2)
    pts = np.array([[0, 0, -1.5], [0, 0, 1.5], [0, 0, -2.5], [0.5, 0, -1.5], [0.4, 0, -1.5], [0, 0.31, -1.5]])
    assert v.contains(pts).tolist() == [True, False, False, False, True, False]
    T = pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 1.0), np.array([0.1, 0.2, 0.3]))
    moved = TrackerVolume(T, 1.0, 2.0, 0.3, 0.2)
    assert moved.contains(pts @ T.rotation.T + T.translation).tolist() == v.contains(pts).tolist()
    cfg = tmp_path / "c.toml"
    tool = "markers = { A = [0, 0, 0], B = [0.1, 0, 0], C = [0, 0.06, 0] }"
    cfg.write_text(f"[encoders.j1]\nlines = 500\n[tools.t]\n{tool}\n[tracker]\nnear = 1\n")
    with pytest.raises(DataError, match=r"\[tracker\]: needs exactly the keys"):
        load_config(cfg)
    assert load_config().tracker is not None


@pytest.mark.slow
def test_invalid_candidates_are_never_chosen(tmp_path, linkage, ur5, capsys):
    """Candidates outside the joint limits, unseen by the tracker or in collision are dropped, never chosen."""
    model = dz.design_model(linkage, "paper", dz.measurement_kind("pose"))
    visible = dz.tracker_visibility(model, load_config())
    rng = np.random.default_rng(4)
    q = linkage.random_configuration(rng, size=300)
    q[:20, 1] = 1.2  # j2's limit is 0.8 rad
    seen = visible(q)
    assert 50 < seen.sum() < 280  # the volume matters
    path = tmp_path / "cands.csv"
    path.write_text(configurations_csv(ConfigurationSet.of(linkage.joint_names, q)))
    assert main(["design", "--from", str(path), "--select", "25", "-o", str(tmp_path / "plan.csv"), "-q"]) == 0
    plan = read_configurations(tmp_path / "plan.csv")
    assert plan.joint_names == linkage.joint_names and len(plan) == 25
    chosen = [int(label[1:]) - 1 for label in plan.labels]
    assert all(i >= 20 and seen[i] for i in chosen)
    assert_close(plan.q, q[chosen], atol=0.0)
    # ur5: folded arms collide with themselves; arms under the floor with it
    q5 = ur5.random_configuration(np.random.default_rng(5), size=160)
    checker = CollisionChecker(ur5)
    hit = ~checker.valid(q5)
    assert hit.sum() > 20
    path5 = tmp_path / "ur5.csv"
    path5.write_text(configurations_csv(ConfigurationSet.of(ur5.joint_names, q5)))
    out = tmp_path / "ur5_plan.csv"
    code = main(
        ["design", "--robot", "ur5", "--kind", "point", "--from", str(path5), "--select", "12", "-o", str(out), "-q"]
    )
    assert code == 0
    chosen5 = [int(label[1:]) - 1 for label in read_configurations(out).labels]
    assert not hit[chosen5].any()


def test_repeated_candidates_are_one_configuration(tmp_path, linkage, capsys):
    """Candidates repeating earlier joint values are dropped (named): a plan never lists one configuration twice."""
    model = dz.design_model(linkage, "paper", dz.measurement_kind("pose"))
    visible = dz.tracker_visibility(model, load_config())
    q = linkage.random_configuration(np.random.default_rng(6), size=400)
    q = q[visible(q)][:30]
    repeated = np.vstack([np.repeat(q[:1], 40, axis=0), q])  # the first configuration 41 times
    path = tmp_path / "cands.csv"
    path.write_text(configurations_csv(ConfigurationSet.of(linkage.joint_names, repeated)))
    out = tmp_path / "plan.csv"
    assert main(["design", "--from", str(path), "--select", "12", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "40 of 70 candidates dropped: the same joint values as an earlier one (c002 = c001, c003 = c001" in err
    plan = read_configurations(out)
    assert len(plan) == 12 and len(np.unique(plan.q, axis=0)) == 12


def test_cli_keep_summary_and_errors(tmp_path, linkage, capsys):
    """--keep adds new configurations only; the summary compares with random sets; bad sizes exit 2."""
    rng = np.random.default_rng(6)
    q = linkage.random_configuration(rng, size=200)
    model = dz.design_model(linkage, "paper", dz.measurement_kind("pose"))
    q = q[dz.tracker_visibility(model, load_config())(q)]
    cands = tmp_path / "c.csv"
    cands.write_text(configurations_csv(ConfigurationSet.of(linkage.joint_names, q)))
    keep = tmp_path / "keep.csv"
    keep.write_text(configurations_csv(ConfigurationSet.of(linkage.joint_names, q[:8], prefix="k")))
    out, js = tmp_path / "plan.csv", tmp_path / "s.json"
    args = ["design", "--from", str(cands), "--keep", str(keep), "--select", "6", "-o", str(out), "--json", str(js)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert (
        "6 of" in text
        and "+ 8 kept" in text
        and "predicted workspace RMS [mm]" in text
        and "random (median of 20)" in text
    )
    plan = read_configurations(out)
    assert np.abs(plan.q[:, None, :] - q[None, :8]).max(axis=2).min() > 1e-9
    summary = json.loads(js.read_text())
    assert summary["kept"] == 8 and summary["selected"] == list(plan.labels) and len(summary["random"]) == 20
    assert main(["design", "--from", str(cands), "--select", str(len(q) + 1), "-o", str(tmp_path / "x.csv")]) == 2
    assert f"only {len(q)} valid candidates" in capsys.readouterr().err
    assert main(["design", "--from", str(cands), "--select", "2", "-o", str(tmp_path / "x.csv")]) == 2
    assert "select at least 3" in capsys.readouterr().err
    assert main(["design", "--from", str(cands), "--select", "5", "-o", str(cands)]) == 2
    assert "refusing to overwrite input" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_a_new_kind_plugs_in_without_touching_the_design(monkeypatch, ur5):
    """A kind in the registry (here: two points of the tool) is designed on like the built-in ones."""
    from pincal.estimation.problem import Rows
    from pincal.kinds import registry
    from pincal.kinds.pose import PointKind
    from pincal.kinds.pose_block import PoseBlock
    from pincal.kinds.pose_set import PoseSet

    class TwoPointsBlock:
        name, measurement = "two points", True

        def __init__(self, model, q):
            n = q.shape[0]
            self.block = PoseBlock(
                model, PoseSet(model.robot.joint_names, tuple(map(str, range(n))), q, np.zeros((n, 3)))
            )

        def evaluate(self, theta, columns, jacobian=True, kinematic=False):
            rows = self.block.evaluate(theta, columns, jacobian, kinematic)
            J = rows.jacobian.reshape(-1, 3, len(columns))
            return Rows(np.repeat(rows.residual, 2), np.concatenate([J, 0.5 * J], axis=1).reshape(-1, len(columns)))

    class TwoPoints(PointKind):
        name = "two"

        def design_block(self, model, q):
            return TwoPointsBlock(model, q)

    monkeypatch.setitem(registry._registry(), "two", TwoPoints())
    space = _space(ur5, "placements", "two", n=120, seed=2)
    assert space.rows == 6 and space.kind == "two"
    sel = dz.select(space, 6, "D")
    assert np.all(np.diff(sel.history) >= 0) and len(sel.indices) == 6


def test_exclude_kept_in_chunks_drops_exactly_the_kept():
    """exclude_kept compares candidates with kept ones chunk by chunk (bounded memory), dropping exactly the kept."""
    from pincal.design.candidates import exclude_kept

    rng = np.random.default_rng(8)
    q = rng.normal(size=(3000, 4))
    kept = rng.choice(3000, size=1000, replace=False)  # 1,000 kept: chunks of 500 candidates
    names = ("a", "b", "c", "d")
    left = exclude_kept(ConfigurationSet.of(names, q), ConfigurationSet.of(names, q[kept] + 1e-12))
    assert len(left) == 2000
    assert_close(left.q, np.delete(q, np.sort(kept), axis=0), atol=0.0)


def _d_states(space, rng, count):
    """Search states: a set of 12 to 20 candidates (with the ridge), one of its slots and the pool left."""
    ridge = dz.search_ridge(space) * np.eye(space.p)
    n = len(space.candidates)
    for _ in range(count):
        chosen = rng.choice(n, size=int(rng.integers(12, 21)), replace=False)
        allowed = np.ones(n, dtype=bool)
        allowed[chosen] = False
        yield space.information(chosen) + ridge, int(chosen[int(rng.integers(len(chosen)))]), np.flatnonzero(allowed)


@pytest.mark.parametrize("which", ["linkage paper", "ur5 placements"])
def test_exchange_bounds_pick_the_candidate_of_the_exact_gains(linkage_space, ur5_space, which):
    """The exchange's downdate bounds and the lazy greedy choose what the exact D gains of the whole pool choose."""
    from pincal.design.search import _best, _Downdates, _lazy_d

    space = linkage_space if which == "linkage paper" else ur5_space
    down = _Downdates(space)
    rng = np.random.default_rng(9)
    for M, j, pool in _d_states(space, rng, 25):
        W = M - space.jacobians[j].T @ space.jacobians[j]
        assert down.best(M, W, j, pool) == _best("D", W, pool, space)[0]
        # lazy greedy: the gains at a smaller M bound those at M
        smaller = W
        previous = dz.gains("D", smaller, space.jacobians, space) - np.linalg.slogdet(smaller)[1]
        assert _lazy_d(M, pool, space, previous.copy()) == _best("D", M, pool, space)[0]


def test_relaxation_on_packed_information_is_the_direct_one(ur5_space):
    """The relaxation's packed M(w) and d_i equal the products with the candidates' Jacobians."""
    from pincal.design.search import _pack, _unpack, packed_information

    s = ur5_space
    A = packed_information(s)
    w = np.random.default_rng(1).random(len(s.candidates))
    J = s.jacobians
    Jw = (J * np.sqrt(w)[:, None, None]).reshape(-1, s.p)
    M = Jw.T @ Jw
    assert_close(_unpack(w @ A, s.p), M, rtol=1e-12, atol=1e-12 * np.abs(M).max())
    Minv = np.linalg.inv(M)
    flat = J.reshape(-1, s.p)
    d = ((flat @ Minv) * flat).sum(axis=1).reshape(len(w), -1).sum(axis=1)
    assert_close(A @ _pack(Minv), d, rtol=1e-9)


def test_cli_names_a_few_parameters_it_leaves_out(tmp_path, capsys):
    """18 non-identifiable UR5 placement parameters: the line names 4 and counts the rest; --verbose lists all."""
    out = tmp_path / "plan.csv"
    argv = ["design", "--robot", "ur5", "--preset", "placements", "--candidates", "120", "--select", "30"]
    said = {}
    for flag in ("", "-v"):
        assert main([*argv, "-o", str(out), *([flag] if flag else [])]) == 0
        err = capsys.readouterr().err
        said[flag] = next(line for line in err.splitlines() if "not identifiable from these candidates" in line)
    short, listed = said[""], said["-v"]
    assert "(18 not identifiable from these candidates: " in short and "and 14 more; --verbose lists them" in short
    assert len(short) < 250
    assert "--verbose" not in listed and len(listed.split("candidates: ", 1)[1].rstrip(")").split(", ")) == 18
