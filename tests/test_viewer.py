"""The viewer page: exaggerated kinematics, errors, meshes, size, and the page in headless Chromium."""

from __future__ import annotations

import base64
import io
import json
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import CHROME_FLAGS, assert_close

from pincal.calibration.identify import calibrate, errors
from pincal.cli import main
from pincal.exceptions import ConfigurationError, UsageError
from pincal.kinds.pose_set import simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_UPDATED
from pincal.model.presets import make_preset
from pincal.outputs.viewer import (
    LEVELS,
    Glyph,
    ViewerScene,
    ViewerSet,
    exaggerate,
    exaggerated_model,
    frame_poses,
    linkage_view,
)
from pincal.outputs.viewer_page import page_data, viewer_html, write_viewer_page
from pincal.simulation.synthetic import perturb_parameters, sample_configurations

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
TIAGO = Path(__file__).resolve().parents[2] / "shared" / "data" / "tiago"
needs_tiago = pytest.mark.skipif(not (TIAGO / "tiago_48_schunk.urdf").is_file(), reason=f"TIAGo data not in {TIAGO}")
try:
    import websocket
except ImportError:  # pragma: no cover - the dev extra installs it
    websocket = None


def browser_test(f):
    """Marks of a test that drives headless Chromium (skipped, saying why, without it)."""
    f = pytest.mark.skipif(websocket is None, reason="websocket-client is not installed (pip install '.[dev]')")(f)
    f = pytest.mark.skipif(
        CHROMIUM is None, reason="chromium is not installed (Debian package 'chromium'); .ci/run installs it"
    )(f)
    return pytest.mark.browser(f)


# Page sizes promised by the issue: a UR5 page of a few MB (meshcat's bundle is 0.85 MB of it).
SIZE_BOUND = {"linkage": 1.5e6, "ur5": 4e6, "tiago": 2e6}


def _calibrated(robot, preset, truth_of, n=(24, 12), noise=(3.5e-4, 1e-3), seed=7):
    """A calibration on simulated noisy poses: (result, identification, verification)."""
    model = CalibrationModel(robot, make_preset(preset, robot))
    rng = np.random.default_rng(seed)
    truth = truth_of(model.parameters, rng)
    sets = [
        simulate_pose_set(model, truth, sample_configurations(model, m, rng), rng, *noise, prefix=p)
        for m, p in zip(n, ("i", "v"), strict=True)
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = calibrate(model, *sets)
    return result, sets[0], sets[1]


@pytest.fixture(scope="module")
def linkage_cal(linkage):
    return _calibrated(linkage, "paper", lambda ps, _rng: ps.values(PAPER_UPDATED))


@pytest.fixture(scope="module")
def ur5_cal(ur5):
    return _calibrated(ur5, "placements", lambda ps, rng: perturb_parameters(ps, rng, 2e-3, 2e-3), noise=(1e-4, 3e-4))


def _scene(cal, **options) -> ViewerScene:
    result, ident, verify = cal
    return ViewerScene.from_model(
        result.model, result.nominal, result.values, {"identification": ident, "verification": verify}, **options
    )


@pytest.fixture(scope="module")
def pages(tmp_path_factory, linkage_cal, ur5_cal):
    """Viewer pages of the linkage, the UR5 and (if the data is there) TIAGo, through the CLI."""
    out = tmp_path_factory.mktemp("pages")
    paths = {
        "linkage": write_viewer_page(out / "linkage.html", _scene(linkage_cal)),
        "ur5": write_viewer_page(out / "ur5.html", _scene(ur5_cal)),
    }
    if (TIAGO / "tiago_48_schunk.urdf").is_file():
        for name, src in (("train", "qualisys_2021-11-30_static_postures.csv"), ("valid", "qualisys_2021-11-26")):
            src = src if src.endswith(".csv") else src + "_static_postures.csv"
            assert main(["import-mocap", str(TIAGO / src), "-o", str(out / f"{name}.csv"), "-q"]) == 0
        args = ["calibrate", str(out / "train.csv"), "--verify", str(out / "valid.csv")]
        args += ["--robot", str(TIAGO / "tiago_48_schunk.urdf"), "--frame", "arm_7_link", "--preset", "offsets"]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert main([*args, "--json", str(out / "tiago.json"), "-q"]) == 0
            view = ["view", str(out / "tiago.json"), "--poses", str(out / "train.csv"), str(out / "valid.csv")]
            assert main([*view, "--html", str(out / "tiago.html"), "-q"]) == 0
        paths["tiago"] = out / "tiago.html"
    return paths


# -- the exaggerated kinematics ---------------------------------------------------------------------


def _power(M_cal: pin.SE3, M_nom: pin.SE3, k: int) -> pin.SE3:
    """``M_cal * D^k`` with ``D = M_cal^-1 M_nom``, by repeated products (no log or exp)."""
    D, out = M_cal.inverse() * M_nom, pin.SE3.Identity()
    for _ in range(k):
        out = out * D
    return M_cal * out


def _chain_by_hand(scene: ViewerScene, k: int, q_twin: np.ndarray, frame: int) -> np.ndarray:
    """The ghost's frame at integer exaggeration ``k``, composed joint by joint."""
    cal, nom = scene.calibrated, scene.nominal
    data = cal.createData()
    pin.forwardKinematics(cal, data, q_twin)
    oMi = [_power(pin.SE3.Identity(), scene.T_ghost, k)]
    for j in range(1, cal.njoints):
        X = cal.jointPlacements[j].inverse() * data.liMi[j]  # the joint's own motion at q
        oMi.append(oMi[cal.parents[j]] * _power(cal.jointPlacements[j], nom.jointPlacements[j], k) * X)
    f = cal.frames[frame]
    return (oMi[f.parentJoint] * _power(f.placement, nom.frames[frame].placement, k)).homogeneous


@pytest.mark.parametrize("robot_name", ["linkage", "ur5"])
def test_exaggerated_ghost_against_independent_chain(robot_name, linkage_cal, ur5_cal):
    """The ghost is the calibrated robot at k = 0, the nominal one at k = 1, the chain of powers at k = 10.

    At k = 1 it stands on ``T_ghost`` and its measured frame is the nominal model's prediction; at
    k = 10 every placement deviation is raised to the 10th power by repeated products (no log or exp)
    and composed joint by joint.
    """
    cal = {"linkage": linkage_cal, "ur5": ur5_cal}[robot_name]
    scene = _scene(cal)
    result, ident, _ = cal
    robot = scene.robot
    frames = [robot.frame_id(robot.frame)] + [
        f for f in range(scene.calibrated.nframes) if scene.calibrated.frames[f].type == pin.BODY
    ]
    nom = scene.nominal.createData()
    for x in scene.twin_configurations("identification")[:5]:
        k0 = frame_poses(*exaggerated_model(scene, 0.0), x, frames)
        assert_close(k0, frame_poses(scene.calibrated, pin.SE3.Identity(), x, frames), atol=1e-12, what="k = 0")
        pin.framesForwardKinematics(scene.nominal, nom, x)
        expected = np.array([(scene.T_ghost * nom.oMf[f]).homogeneous for f in frames])
        assert_close(frame_poses(*exaggerated_model(scene, 1.0), x, frames), expected, atol=1e-12, what="k = 1")
        k10 = frame_poses(*exaggerated_model(scene, 10.0), x, frames)
        assert_close(k10, [_chain_by_hand(scene, 10, x, f) for f in frames], atol=1e-10, what="k = 10")
    # the ghost's measured frame (k = 1) is where the nominal model predicts the measurement
    m, base = exaggerated_model(scene, 1.0)
    R_pred, p_pred = result.model.predict(result.nominal, ident.q)
    tool = robot.frame_id(robot.frame)
    B = scene.T_base_ref
    for i, x in enumerate(scene.twin_configurations("identification")[:5]):
        ghost = frame_poses(m, base, x, [tool])[0]
        assert_close(ghost[:3, 3], B.act(p_pred[i]), atol=1e-12, what="ghost tool position")
        assert_close(ghost[:3, :3], B.rotation @ R_pred[i], atol=1e-12, what="ghost tool rotation")


def test_exaggerate_is_a_one_parameter_subgroup():
    """exaggerate(k1 + k2) = M_cal D^k1 D^k2 (deviations add in the Lie algebra), for k in the page's levels."""
    rng = np.random.default_rng(3)
    M_cal = pin.SE3.Random()
    M_nom = M_cal * pin.exp6(rng.normal(scale=2e-3, size=6))
    D = M_cal.inverse() * M_nom
    for k in LEVELS:
        a = exaggerate(M_cal, M_nom, k)
        b = M_cal * (M_cal.inverse() * exaggerate(M_cal, M_nom, k - 1)) * D
        assert_close(a.homogeneous, b.homogeneous, atol=1e-9, what=f"k = {k}")


def test_page_errors_are_the_calibration_metrics(linkage_cal, ur5_cal):
    """Per-pose errors and RMS in the page equal DESIGN's metrics from pincal.calibration.identify.errors."""
    for cal in (linkage_cal, ur5_cal):
        result, ident, verify = cal
        data = page_data(_scene(cal))
        for poses, d in zip((ident, verify), data["sets"], strict=True):
            for key, theta in (("after", result.values), ("before", result.nominal)):
                stats = errors(result.model, theta, poses)
                assert_close(d["rms"][f"{key}_mm"], stats.rms_translation * 1e3, rtol=1e-9, what=key)
                assert_close(d["rms"][f"{key}_mrad"], stats.rms_rotation * 1e3, rtol=1e-9, what=key)
            _, p_pred = result.model.predict(result.values, poses.q)
            assert_close(d["errors"]["after_xyz_mm"], (poses.position - p_pred) * 1e3, atol=1e-9, what="dxyz")


def test_meshes_embedded_once_and_page_is_clean(ur5_cal, pages):
    """Each mesh file is embedded once (both robots share it); no deprecated meshcat mesh message is used."""
    data = page_data(_scene(ur5_cal))
    assert len(data["meshes"]) == 7 and len(data["visuals"]) == 7  # base .. wrist3
    assert sorted({v["mesh"] for v in data["visuals"]}) == list(range(7))
    html = pages["ur5"].read_text()
    for m in data["meshes"]:
        assert html.count(m["positions"]) == 1
    assert "_meshfile_geometry" not in html.split('id="pincal-data"')[1]
    assert "<title>ur5 · preset placements · pincal viewer</title>" in html


def test_page_sizes(pages):
    """The pages stay under their bounds (UR5: a few MB, not 18.8 MB)."""
    for name, path in pages.items():
        size = path.stat().st_size
        assert size < SIZE_BOUND[name], f"{name}: {size / 1e6:.2f} MB >= {SIZE_BOUND[name] / 1e6:.1f} MB"


def test_scene_checks_and_partial_sets(linkage_cal, ur5_cal):
    """Bad scenes are refused saying what is valid; a set with fewer joints holds the rest at neutral."""
    scene = _scene(linkage_cal)
    with pytest.raises(UsageError, match="at least one set"):
        replace(scene, sets=())
    bogus = ViewerSet("x", ("1",), np.zeros((1, 1)), ("bogus",))
    with pytest.raises(ConfigurationError, match=r"joints bogus are not independent joints .* has j1, j2, j4, j5"):
        replace(scene, sets=(bogus,))
    with pytest.raises(ConfigurationError, match=r"expected \(m > 0, 4\)"):
        replace(scene, sets=(ViewerSet("x", ("1",), np.zeros((1, 3))),))
    with pytest.raises(UsageError, match="valid kinds: point, plane, sphere, frustum"):
        Glyph("cone", np.eye(4))
    result = ur5_cal[0]
    robot = result.model.robot
    partial = ViewerSet("partial", ("a",), np.array([[0.3, -0.2]]), ("elbow_joint", "shoulder_pan_joint"))
    scene = replace(_scene(ur5_cal), sets=(partial,))
    expected = robot.neutral()
    expected[robot.joint_names.index("elbow_joint")] = 0.3
    expected[robot.joint_names.index("shoulder_pan_joint")] = -0.2
    assert_close(scene.twin_configurations("partial")[0], robot.expand(expected), what="partial set")
    # without measurements the page still has configurations to step through, and other glyphs
    result = linkage_cal[0]
    glyph = Glyph("plane", np.eye(4), 0.1, "table")
    bare = ViewerScene.from_model(result.model, result.nominal, result.values, glyphs=(glyph,))
    data = page_data(bare)
    assert data["sets"][0]["measured"] is None and len(data["sets"][0]["labels"]) == 8
    assert data["view"] == [float(x) for x in linkage_view()[:3].ravel()]
    assert "measured planes" in viewer_html(bare)
    # names from files cannot break out of the page's script or markup
    odd = replace(bare, sets=(ViewerSet("a</script><!--<b>", ("<i>",), np.zeros((1, 4))),))
    page = viewer_html(odd)
    assert "a</script>" not in page and "<b>" not in page and "<i>" not in page


def test_serve_is_the_html_page_and_stops_on_sigterm(linkage_cal, tmp_path):
    """``pincal view`` serves on loopback exactly the page ``--html`` writes, and SIGTERM ends it cleanly."""
    result, ident, verify = linkage_cal
    from pincal.calibration.result_file import result_to_dict
    from pincal.kinds.pose_set import write_pose_set

    (tmp_path / "r.json").write_text(json.dumps(result_to_dict(result, "linkage", "paper")))
    write_pose_set(tmp_path / "verification.csv", verify)
    args = [str(tmp_path / "r.json"), "--poses", str(tmp_path / "verification.csv")]
    assert main(["view", *args, "--html", str(tmp_path / "v.html"), "-q"]) == 0
    proc = subprocess.Popen(
        [sys.executable, "-m", "pincal.cli", "view", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("viewer at http://127.0.0.1:") and "(loopback only)" in line, line
        url = line.split()[2]
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.read() == (tmp_path / "v.html").read_bytes()
        children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
        assert children == [], "the server must not start child processes"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            assert proc.wait(timeout=10) == 0
        finally:
            proc.kill()


# -- in headless Chromium ----------------------------------------------------------------------------


class Chromium:
    """Headless Chromium driven through the DevTools protocol (websocket-client)."""

    # No --disable-gpu: with software compositing Chromium itself logs "GPU stall due to
    # ReadPixels" warnings for any WebGL canvas; SwiftShader through ANGLE renders silently.
    FLAGS = (
        "--headless",
        "--no-sandbox",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
    )

    def __init__(self, size=(1000, 640)):
        self.profile = tempfile.mkdtemp(prefix="pincal-chromium-")
        self.proc = subprocess.Popen(
            [CHROMIUM, *self.FLAGS, f"--user-data-dir={self.profile}", "--remote-debugging-port=0"]
            + [f"--window-size={size[0]},{size[1]}", "about:blank"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        port_file = Path(self.profile) / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not (port_file.is_file() and len(port_file.read_text().split()) >= 2):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.close()
                raise RuntimeError("chromium did not start its DevTools server")
            time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            target = next(t for t in json.loads(r.read()) if t["type"] == "page")
        self.ws = websocket.create_connection(target["webSocketDebuggerUrl"], timeout=60, suppress_origin=True)
        self.next_id, self.events = 0, []
        for domain in ("Runtime", "Log", "Page", "Network"):
            self.call(f"{domain}.enable")

    def call(self, method: str, **params):
        """Send one DevTools command and return its result (events received meanwhile are kept)."""
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def eval(self, expression: str, await_promise: bool = False):
        """The value of a JavaScript expression in the page."""
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=await_promise)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def open(self, url: str, timeout: float = 90) -> None:
        """Navigate to ``url`` and wait until the page says it is ready."""
        self.events.clear()
        self.call("Page.navigate", url=url)
        deadline = time.monotonic() + timeout
        while not self.eval("!!(window.pincal && window.pincal.ready)"):
            if time.monotonic() > deadline:
                raise TimeoutError(f"{url} not ready: {self.messages()}")
            time.sleep(0.1)

    def settle(self, frames: int = 4) -> None:
        """Wait for ``frames`` animation frames (the page renders on the next one)."""
        self.eval(
            f"new Promise(r => {{ let n = {frames}; const f = () => (--n > 0 ? requestAnimationFrame(f) : r(1));"
            " requestAnimationFrame(f); })",
            True,
        )

    def screenshot(self) -> np.ndarray:
        """The rendered page as an RGB array."""
        from PIL import Image

        self.settle()
        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)

    def messages(self) -> list[str]:
        """Console messages of level warning or above, uncaught exceptions, failed loads."""
        self.settle(2)
        out = []
        for m in self.events:
            method, p = m.get("method"), m.get("params", {})
            if method == "Runtime.consoleAPICalled" and p["type"] in ("warning", "error", "assert"):
                args = " ".join(str(a.get("value", a.get("description"))) for a in p["args"])
                out.append(f"console.{p['type']}: {args}")
            elif method == "Log.entryAdded" and p["entry"]["level"] in ("warning", "error"):
                out.append(f"log {p['entry']['level']}: {p['entry']['text']}")
            elif method == "Runtime.exceptionThrown":
                out.append(f"exception: {p['exceptionDetails'].get('exception', {}).get('description')}")
            elif method == "Network.loadingFailed":
                out.append(f"failed load: {p.get('errorText')}")
        return out

    def requests(self) -> list[str]:
        """URLs the page requested."""
        return [m["params"]["request"]["url"] for m in self.events if m.get("method") == "Network.requestWillBeSent"]

    def frame(self, layer: str, name: str) -> np.ndarray:
        """Pose of frame ``name`` of the ``calibrated`` or ``nominal`` robot in the page (scene coordinates)."""
        return np.array(self.eval(f"pincal.frame({json.dumps(layer)}, {json.dumps(name)})")).reshape(4, 4)

    def click(self, selector: str) -> None:
        """Click the element of ``selector``."""
        self.eval(f"document.querySelector({json.dumps(selector)}).click()")

    def close(self) -> None:
        """Stop the browser and remove its profile."""
        if getattr(self, "ws", None) is not None:
            self.ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        shutil.rmtree(self.profile, ignore_errors=True)


@pytest.fixture(scope="module")
def chromium():
    browser = Chromium()
    yield browser
    browser.close()


def _page(pages, name):
    if name not in pages:
        pytest.skip(f"TIAGo data not in {TIAGO}")
    return pages[name].as_uri()


@browser_test
@pytest.mark.parametrize("name", ["linkage", "ur5", "tiago"])
def test_page_loads_offline_silently_with_title_and_legend(name, pages, chromium):
    """The page loads offline and silently, with title, RMS before -> after, legend and scale in the DOM.

    Offline: no request other than file: and data: URLs. Silent: no console message of level warning
    or above, no uncaught exception, no failed load.
    """
    chromium.open(_page(pages, name))
    assert chromium.messages() == []
    assert all(u.startswith(("file:", "data:")) for u in chromium.requests()), chromium.requests()
    preset = {"linkage": "paper", "ur5": "placements", "tiago": "offsets"}[name]
    assert chromium.eval("document.getElementById('pc-title').innerText").endswith(f"preset {preset}")
    rms = chromium.eval("document.getElementById('pc-rms').innerText").splitlines()
    assert len(rms) == 2 and all(" → " in line and "mm" in line for line in rms), rms
    text = chromium.eval("document.getElementById('pc-panel').innerText")
    for words in ("RMS error before → after", "calibrated robot (after)", "nominal ghost (before)"):
        assert words in text, words
    for words in ("error after", "error before", "|error| after [mm]", "|error| before [mm]", "×1000"):
        assert words in text, words
    assert ("measured point" if name == "tiago" else "measured frame") in text


def _levels(chromium, k: int) -> None:
    chromium.click(f'#pc-levels button[data-level="{k}"]')
    assert chromium.eval("pincal.state().level") == k


@browser_test
def test_exaggeration_changes_the_image_and_is_exact(pages, chromium, linkage_cal):
    """Switching x1 -> x10 changes the image; what the page draws at any k up to its limit is exact.

    The ghost's frames are the exaggerated model's (Python FK) and the measured frame is drawn at
    p_pred + k (p_meas - p_pred), R_pred exp(k log(R_pred^T R_meas)), to 1e-9 m, at the levels'
    buttons and at a k between them (the continuous slider).
    """
    scene = _scene(linkage_cal)
    k_max = page_data(scene)["k_max"]
    chromium.open(_page(pages, "linkage"))
    _levels(chromium, 1)
    one = chromium.screenshot()
    _levels(chromium, 10)
    ten = chromium.screenshot()
    assert _changed(one, ten) > 2000, "the image did not change with the exaggeration"
    x = scene.twin_configurations("identification")[0]
    tool = scene.robot.frame_id(scene.robot.frame)
    for k in (1, 10, 3.7, k_max):
        if k in LEVELS:
            _levels(chromium, k)
        else:
            chromium.eval(f"pincal.setLevel({k!r})")
        m, base = exaggerated_model(scene, k)
        for name in ("link2", "link4", "ee"):
            f = scene.calibrated.getFrameId(name, pin.BODY)
            assert_close(chromium.frame("nominal", name), frame_poses(m, base, x, [f])[0], atol=1e-9, what=name)
            calibrated = frame_poses(scene.calibrated, pin.SE3.Identity(), x, [f])[0]
            assert_close(chromium.frame("calibrated", name), calibrated, atol=1e-9, what=name)
        pred = frame_poses(scene.calibrated, pin.SE3.Identity(), x, [tool])[0]
        meas = scene.T_base_ref * pin.SE3(scene.sets[0].rotation[0], scene.sets[0].position[0])
        drawn = np.array(chromium.eval("pincal.measurement(0, 0)")).reshape(4, 4)
        assert_close(drawn[:3, 3], pred[:3, 3] + k * (meas.translation - pred[:3, 3]), atol=1e-9, what="p")
        R = pred[:3, :3] @ pin.exp3(k * pin.log3(pred[:3, :3].T @ meas.rotation))
        assert_close(drawn[:3, :3], R, atol=1e-9, what="R")
    assert chromium.messages() == []


@browser_test
@pytest.mark.slow
def test_selecting_a_pose_moves_the_robot_and_shows_its_errors(pages, chromium, linkage_cal):
    """Choosing a set and a pose moves the robot to that pose's FK and shows its errors; play steps on."""
    scene = _scene(linkage_cal)
    data = page_data(scene)
    chromium.open(_page(pages, "linkage"))
    before = chromium.frame("calibrated", "link4")
    chromium.eval("const s = document.getElementById('pc-set'); s.value = '1'; s.dispatchEvent(new Event('change'))")
    chromium.eval("const p = document.getElementById('pc-pose'); p.value = '5'; p.dispatchEvent(new Event('input'))")
    assert chromium.eval("pincal.state().set") == 1 and chromium.eval("pincal.state().pose") == 5
    after = chromium.frame("calibrated", "link4")
    assert np.abs(after - before).max() > 1e-3, "the robot did not move"
    x = scene.twin_configurations("verification")[5]
    f = scene.calibrated.getFrameId("link4", pin.BODY)
    assert_close(after, frame_poses(scene.calibrated, pin.SE3.Identity(), x, [f])[0], atol=1e-9, what="pose 6")
    readout = chromium.eval("document.getElementById('pc-readout').innerText")
    v = data["sets"][1]
    assert f"verification pose {v['labels'][5]} (6 of {len(v['labels'])})" in readout
    assert f"{v['errors']['after_mm'][5]:.3f}" in readout and f"{v['errors']['before_mm'][5]:.3f}" in readout
    chromium.click("#pc-next")
    assert chromium.eval("pincal.state().pose") == 6
    chromium.click("#pc-play")
    time.sleep(1.5)  # one step every 1.2 s
    chromium.click("#pc-play")
    assert chromium.eval("pincal.state().pose") == 7 and not chromium.eval("pincal.state().playing")
    assert chromium.messages() == []


def _changed(a: np.ndarray, b: np.ndarray) -> int:
    """Number of pixels that differ by more than 30 in some channel."""
    return int(np.sum(np.abs(a - b).max(axis=-1) > 30))


@browser_test
@pytest.mark.slow
def test_layer_toggles_hide_their_layer(pages, chromium):
    """Unticking a layer (ghost, errors, a set) changes the image; ticking it again restores it."""
    chromium.open(_page(pages, "linkage"))
    _levels(chromium, 10)
    full = chromium.screenshot()
    for selector in ('[data-layer="ghost"]', '[data-layer="after"]', '[data-set="verification"]'):
        chromium.click(selector)
        assert _changed(full, chromium.screenshot()) > 100, selector
        chromium.click(selector)
    assert _changed(full, chromium.screenshot()) == 0
    assert chromium.messages() == []


@browser_test
def test_linkage_is_framed_and_visible(pages, chromium):
    """At load the camera frames the robot: its red link is visible and the robot covers a fair part of the view."""
    chromium.open(_page(pages, "linkage"))
    im = chromium.screenshot()
    pane = im[:, 310:]  # right of the side panel (300 px)
    red = (pane[..., 0] > 150) & (pane[..., 1] < 110) & (pane[..., 2] < 110)
    assert red.sum() > 300, "the robot's red link is not visible"
    ys, xs = np.nonzero(red)
    assert xs.min() > 0 and xs.max() < pane.shape[1] - 1 and ys.min() > 0 and ys.max() < pane.shape[0] - 1


def _nonblank(png: Path) -> tuple[float, int]:
    from PIL import Image

    im = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    # the robot's link colours (blue crank 0.2 0.45 0.8, red link 0.75 0.25 0.25) stand out of
    # meshcat's blue-grey background; count strongly red pixels
    red = int(np.sum((im[..., 0] > 150) & (im[..., 1] < 110) & (im[..., 2] < 110)))
    return float(im.std()), red


@pytest.mark.browser
@pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (Debian package 'chromium'); .ci/run installs it"
)
def test_viewer_page_renders_in_headless_chromium(demo, tmp_path):
    """Pincal view --html writes an offline page that headless Chromium renders with the robot."""
    page = tmp_path / "view.html"
    assert (
        main(
            [
                "view",
                str(demo / "result.json"),
                "--poses",
                str(demo / "poses" / "verification.csv"),
                "--html",
                str(page),
                "-q",
            ]
        )
        == 0
    )
    shot = tmp_path / "shot.png"
    subprocess.run(
        [
            CHROMIUM,
            *CHROME_FLAGS,
            f"--user-data-dir={tmp_path / 'profile'}",
            "--window-size=900,700",
            "--virtual-time-budget=8000",
            f"--screenshot={shot}",
            page.as_uri(),
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    std, red = _nonblank(shot)
    assert std > 10.0, "screenshot is blank"
    assert red > 50, "the robot's red link is not visible"


def test_view_serves_on_loopback(demo):
    """Without --html the viewer serves on 127.0.0.1 and prints its URL."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "pincal.cli", "view", str(demo / "result.json")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert "viewer at http://127.0.0.1:" in line, line + proc.stderr.read() if proc.poll() is not None else line
        import urllib.request

        url = line.split("viewer at ")[1].split()[0]
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


# -- many poses: filters, order, scales, emphasis, continuous exaggeration, units ------------------------


def test_skeleton_whenever_meshes_are_missing(ur5, ur5_cal, tmp_path):
    """A URDF whose package:// meshes are not found gets the joint skeleton; --package-path finds them again."""
    from pincal.model.robot import load_robot

    result, ident, _ = ur5_cal
    copy = tmp_path / "ur5.urdf"
    copy.write_text(ur5.urdf_path.read_text())  # outside its package: package://example-robot-data/... is lost
    share = ur5.urdf_path.parents[3]  # the folder holding the package example-robot-data
    for package_path, skeleton in (((), True), ((share,), False)):
        robot = load_robot(copy, frame=ur5.frame, package_path=package_path)
        model = CalibrationModel(robot, make_preset("placements", robot))
        scene = ViewerScene.from_model(model, result.nominal, result.values, {"identification": ident})
        data = page_data(scene)
        assert data["skeleton"] is skeleton and (data["missing_meshes"] > 0) is skeleton
        assert (len(data["meshes"]) > 0) is not skeleton


def test_ghost_limit_keeps_it_on_screen(ur5_cal):
    """The exaggeration's limit keeps every ghost joint near the camera's centre; the next step does not."""
    from pincal.outputs.viewer_page import _K_GRID, ON_SCREEN

    scene = _scene(ur5_cal)
    data = page_data(scene)
    k = data["k_max"]
    assert 1 <= k <= LEVELS[-1] and data["default_level"] <= k
    camera = data["camera"]
    x = np.concatenate([scene.twin_configurations(s.name) for s in scene.sets])
    twin = scene.calibrated

    sampled = x[np.linspace(0, len(x) - 1, min(24, len(x))).astype(int)]  # (the page samples 24)

    def joints(m, base):
        g = m.createData()
        out = []
        for q in sampled:
            pin.forwardKinematics(m, g, q)
            out += [(base * g.oMi[j]).translation for j in range(1, twin.njoints)]
        return np.array(out)

    floor = min(0.0, joints(twin, pin.SE3.Identity())[:, 2].min()) - 0.05 * camera["radius"]

    def on_screen(k):  # near the camera's centre and not through the floor (a UR5 stands on it)
        g = joints(*exaggerated_model(scene, k))
        return (
            np.linalg.norm(g - camera["centre"], axis=1).max() <= ON_SCREEN * camera["radius"]
            and g[:, 2].min() >= floor
        )

    assert on_screen(k)
    assert k < LEVELS[-1], "a ghost 2 mm off at x1000 leaves the screen: the limit must bind here"
    nxt = float(_K_GRID[np.searchsorted(_K_GRID, k * (1 + 1e-9))])
    assert not on_screen(nxt)  # the limit is where the ghost leaves


def _colour(mm: float, top: float) -> np.ndarray:
    """The page's colour of an error (viewer.js colourOf), as RGB 0-255."""
    from pincal.outputs.viewer_page import COLOUR_SCALE

    stops = np.array([[int(c[i : i + 2], 16) for i in (1, 3, 5)] for c in COLOUR_SCALE], dtype=float)
    x = max(0.0, min(1.0, mm / top)) * (len(stops) - 1)
    i = min(int(x), len(stops) - 2)
    return stops[i] + (stops[i + 1] - stops[i]) * (x - i)


@browser_test
def test_controls_for_many_poses(pages, chromium, ur5_cal):
    """The controls a calibration engineer needs for many poses, in Chromium.

    meshcat's own "Open Controls" is hidden; "worst 10" shows the ten largest errors after; the
    order "by error after" steps worst first; after- and before-tubes have their own colour scales;
    the camera turns to the current pose; the exaggeration is continuous and stops at the page's
    limit; every readout has its unit.
    """
    data = page_data(_scene(ur5_cal))
    ident = data["sets"][0]
    after = np.array(ident["errors"]["after_mm"])
    worst = np.argsort(-after, kind="stable")
    chromium.open(_page(pages, "ur5"))
    assert chromium.eval("[...document.querySelectorAll('.dg')].every((e) => e.offsetParent === null)")
    assert chromium.eval("getComputedStyle(pincal.viewer.gui.domElement).display") == "none"

    def choose(select, value):
        chromium.eval(
            f"(() => {{ const s = document.getElementById({json.dumps(select)}); s.value = {json.dumps(value)};"
            " s.dispatchEvent(new Event('change')); })()"
        )

    choose("pc-order", "after")
    assert chromium.eval("pincal.state().pose") == worst[0]
    chromium.click("#pc-next")
    assert chromium.eval("pincal.state().pose") == worst[1]
    choose("pc-show", "10")
    shown = chromium.eval("pincal.shownPoses()")
    assert sorted(shown[0]) == sorted(worst[:10].tolist())  # the worst 10 of each set
    worst_v = np.argsort(-np.array(data["sets"][1]["errors"]["after_mm"]), kind="stable")
    assert sorted(shown[1]) == sorted(worst_v[:10].tolist())
    choose("pc-show", "current")
    assert chromium.eval("pincal.shownPoses()") == [[int(worst[1])], []]
    choose("pc-show", "all")
    assert len(chromium.eval("pincal.shownPoses()")[0]) == len(after)
    # one colour scale each: the worst after-error is at the top of its scale, not a pale blue
    for key in ("after", "before"):
        errors = np.array(ident["errors"][f"{key}_mm"])
        for i in (int(np.argmax(errors)), int(np.argmin(errors))):
            hexa = chromium.eval(f"pincal.colour(0, {i}, {json.dumps(key)})")
            rgb = np.array([int(hexa[k : k + 2], 16) for k in (1, 3, 5)], dtype=float)
            assert np.abs(rgb - _colour(errors[i], data["scales_mm"][key])).max() <= 1.5, (key, i)
    # the camera follows the current pose's measured frame (three.js: (x, z, -y) of the scene)
    p = np.array(chromium.eval("pincal.measurement(0, pincal.state().pose)")).reshape(4, 4)[:3, 3]
    assert_close(chromium.eval("pincal.cameraTarget()"), [p[0], p[2], -p[1]], atol=1e-9, what="camera target")
    # continuous exaggeration, clamped to the on-screen limit
    chromium.eval(
        "(() => { const k = document.getElementById('pc-k'); k.value = '0.6'; k.dispatchEvent(new Event('input')); })()"
    )
    assert chromium.eval("pincal.state().level") == pytest.approx(10**0.6, rel=1e-9)  # (log scale)
    assert "×4.0" in chromium.eval("document.getElementById('pc-k-value').innerText")
    chromium.eval("pincal.setLevel(1e6)")
    assert chromium.eval("pincal.state().level") == pytest.approx(data["k_max"])
    disabled = chromium.eval("[...document.querySelectorAll('#pc-levels button')].filter((b) => b.disabled).length")
    assert disabled == sum(k > data["k_max"] * (1 + 1e-9) for k in data["levels"])
    readout = chromium.eval("document.getElementById('pc-readout').innerText")
    assert "|Δp| [mm]" in readout and "Δx [mm]" in readout and "|Δθ| [mrad]" in readout
    assert f"{ident['joint_names'][0]} " in readout and " °" in readout
    assert f"2 of {len(after)} by the error after (1: the worst)" in readout
    assert chromium.messages() == []
