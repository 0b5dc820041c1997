"""The README's quick start: its test command is the one CI runs, and its run and analyze
commands work on the shipped scene as typed."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    # the one line that installs and runs the whole suite (the daily runs on other Pythons follow it)
    cmd = [ln.strip() for ln in ci.splitlines() if ln.startswith("python -m pip install") and "pytest" in ln]
    assert len(cmd) == 1
    assert cmd[0] in readme


def test_ci_tests_the_lowest_and_highest_python_claimed():
    import re

    claimed = re.findall(r"Python :: (3\.\d+)\"", (ROOT / "pyproject.toml").read_text())
    floor = re.search(r'requires-python = ">=(3\.\d+)"', (ROOT / "pyproject.toml").read_text()).group(1)
    loop = re.search(r"^for version in (.+); do$", (ROOT / ".ci" / "run").read_text(), re.M).group(1).split()
    key = lambda v: tuple(map(int, v.split(".")))  # noqa: E731
    claimed.sort(key=key)
    assert claimed[0] == floor
    assert loop == [claimed[0], claimed[-1]]


def _readme_command(prefix: str) -> str:
    """The README's one indented command line that starts with `prefix`."""
    lines = [ln.strip() for ln in (ROOT / "README.md").read_text().splitlines() if ln.startswith("    ")]
    found = [ln for ln in lines if ln.startswith(prefix)]
    assert len(found) == 1, (prefix, found)
    return found[0]


@pytest.mark.slow  # two real processes, ~15 s (35 s on a loaded machine)
def test_quick_start_scene_runs_and_its_analyze_command_works(tmp_path):
    """Issue 20 (7): the README's quick start, as a newcomer types it, on a short run of its
    scene (200 of its 2000 steps): `run` then the README's `analyze` line verbatim,
    in the folder the run wrote to. The analysis names a D_eff, tail exponents and writes
    the figures the README lists (g(r, θ) and the swimmers' MSD among them)."""
    import json
    import shlex
    import subprocess
    import sys

    install_and_run = _readme_command("python -m pip install -e . && squirmsim run ")
    run = install_and_run.split("&&", 1)[1].split()
    assert run[:2] == ["squirmsim", "run"] and run[2] == "configs/quickstart.toml"
    analyze = _readme_command("squirmsim analyze all quickstart.h5")
    cli = [sys.executable, "-m", "squirmsim.cli"]
    r = subprocess.run(
        [*cli, "run", str(ROOT / run[2]), *run[3:], "--set", "time.steps=200"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "quickstart.h5").is_file()
    args = shlex.split(analyze)
    r = subprocess.run([*cli, *args[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "msd: D_eff = " in r.stdout and "µm²/s" in r.stdout and "tails: Δt = " in r.stdout, r.stdout
    out = tmp_path / "analysis"
    for fig in ("msd_log", "pdf_log", "pdf_tails", "kurtosis", "pair_distribution", "swimmer_msd", "polar_order"):
        assert (out / f"{fig}.png").is_file(), fig
    assert "msd" in json.loads((out / "summary.json").read_text())
