"""The README's quickstart is what CI runs."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_quickstart_is_two_commands_run_by_ci():
    """The README starts with exactly two quickstart commands and .ci/run runs both verbatim."""
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"## Quickstart.*?```bash\n(.*?)```", readme, re.S)
    assert block, "README has no quickstart block"
    commands = [c for c in block.group(1).splitlines() if c.strip()]
    assert len(commands) == 2
    assert "pincal demo" in commands[0] and "pytest" in commands[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for command in commands:
        assert command in ci, f"{command!r} is not run by .ci/run"


def test_python_example_runs_as_written(tmp_path, monkeypatch, capsys):
    """The README's Python example runs as written (in a fresh folder) and says what it promises."""
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"## Python.*?```python\n(.*?)```", readme, re.S)
    assert block, "README has no Python example"
    monkeypatch.chdir(tmp_path)
    exec(compile(block.group(1), "README.md", "exec"), {"__name__": "readme"})
    out = capsys.readouterr().out
    assert "--preset auto" in out and "verification (30 poses)" in out and "CalibrationResult(robot='linkage'" in out
    for name in ("ur5_result.json", "ur5_calibrated.urdf", "ur5_report/report.html"):
        assert (tmp_path / name).is_file(), name


def test_readme_documents_exit_statuses_and_units():
    """The README's command-line section lists every exit status and the units."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Command line")[1].split("\n## ")[0]
    for status in ("| 0 |", "| 1 |", "| 2 |", "| 3 |", "| 130 |"):
        assert status in section, status
    assert "--check" in section and "scalar-last" in section and "m, rad" in section


def _user_docs() -> dict[str, str]:
    return {p.name: p.read_text() for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]}


def test_docs_stand_on_the_package_alone():
    """README and docs point at nothing a user of the package lacks, and use no internal wording.

    No ``../shared`` or ``shared/data`` path (the TIAGo data are named by where they are published),
    no design document of the project's own, no "issue N"; every local link and image exists.
    """
    for name, text in _user_docs().items():
        for bad in (r"\.\./shared", r"shared/data", r"\bDESIGN\b", r"[Ii]ssue \d+", r"this session"):
            assert not re.search(bad, text), f"{name}: {bad}"
        folder = ROOT if name == "README.md" else ROOT / "docs"
        for target in re.findall(r"\]\(([^)#\s]+)\)", text):
            if not target.startswith(("http://", "https://")):
                assert (folder / target).exists(), f"{name}: link {target} does not exist"
    readme = _user_docs()["README.md"]
    assert "figaroh-examples" in readme and "DATA=" in readme  # where the TIAGo data come from, a path of yours


def test_screenshots_are_in_docs_and_linked():
    """The report and viewer screenshots (demo, TIAGo's skeleton, a 1,000-pose UR5) are PNGs linked from docs."""
    shots = _user_docs()["screenshots.md"]
    for png in ("report-demo.png", "viewer-demo.png", "viewer-tiago.png", "viewer-ur5-1000.png", "report-ur5.png"):
        assert f"]({png})" in shots and (ROOT / "docs" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    assert "docs/screenshots.md" in _user_docs()["README.md"]
