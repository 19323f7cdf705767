"""The README's Python examples run as written, each on its own, from a directory whose
``analysis.py``, ``systems.py``, ``diagrams/`` ... would shadow generic top-level packages;
the Quick start keeps its two commands."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SHADOWS = ("analysis.py", "systems.py", "planners.py", "hw.py", "diagrams/__init__.py")

# Runs one example in a fresh namespace, then prints what it defined as JSON: arrays as
# their shape and (when small) values, dicts and numbers as they are.
RUNNER = """
import json, sys
import numpy as np
namespace = {}
exec(compile(open(sys.argv[1]).read(), "example", "exec"), namespace)
def plain(v):
    if isinstance(v, np.ndarray):
        return {"shape": list(v.shape), "values": v.tolist() if v.size <= 64 else None}
    if isinstance(v, dict):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, (bool, int, float, str, type(None))):
        return v
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    return repr(type(v))
summary = {k: plain(v) for k, v in namespace.items() if not k.startswith("_")}
print("SUMMARY" + json.dumps(summary, default=float))
"""


@pytest.fixture(scope="module")
def shadowed(tmp_path_factory):
    """A working directory full of modules named like our folders, each failing loudly."""
    where = tmp_path_factory.mktemp("shadowed")
    for name in SHADOWS:
        path = where / name
        path.parent.mkdir(exist_ok=True)
        path.write_text(f"raise ImportError('the user\\'s {name} was imported')\n")
    (where / "runner.py").write_text(RUNNER)
    return where


def examples():
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def run_example(block: str, where: Path) -> tuple[dict, str]:
    script = where / "example.py"
    script.write_text(block)
    done = subprocess.run(
        [sys.executable, "runner.py", "example.py"],
        cwd=where,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    out, _, summary = done.stdout.rpartition("SUMMARY")
    return json.loads(summary), out


def test_every_readme_example_runs_on_its_own_beside_shadowing_modules(shadowed):
    blocks = examples()
    assert len(blocks) >= 3
    defined: dict = {}
    printed = ""
    for block in blocks:
        summary, out = run_example(block, shadowed)
        defined.update(summary)
        printed += out
    assert "final pose" in printed
    assert defined["xdot"]["shape"] == [1000, 4]
    assert defined["A"]["values"][3][1] > 0  # the upright cart-pole is unstable
    assert defined["report"]["stable"] is True
    assert defined["report"]["margins"]["phase_deg"] >= 60.0  # the LQR guarantee
    # The safety filter's example: never touched the obstacle and went round it.
    assert defined["clearance"] >= 0.0 and defined["travelled"] > 1.0
    # The region of attraction's example: sound and inside the sampled basin.
    assert defined["consistent"] is True
    assert 0.25 < defined["certified"][0] <= defined["sampled"][0]
    assert defined["settled"] == 1000  # the batch simulation's example


def test_the_cli_runs_beside_shadowing_modules(shadowed):
    console = Path(sys.executable).with_name("modelfirst")
    for command in (
        [sys.executable, "-m", "modelfirst.diagrams.cli", "list", "--json"],
        [str(console), "list", "--json"],
    ):
        done = subprocess.run(command, cwd=shadowed, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr[-3000:]
        names = {row["name"] for row in json.loads(done.stdout)}
        assert {"motor-p", "grid-20", "rover-square"} <= names
    done = subprocess.run(
        [str(console), "run", "motor-p", "--json"],
        cwd=shadowed,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    metrics = json.loads(done.stdout)["metrics"]
    expected = metrics["time_constant_expected_s"]
    assert metrics["time_constant_s"] == pytest.approx(expected, rel=1e-2)


def test_quick_start_has_exactly_two_commands_and_ci_runs_the_second():
    text = README.read_text()
    block = re.search(r"## Quick start.*?```\n(.*?)```", text, flags=re.S).group(1)
    commands = [line for line in block.splitlines() if line.strip()]
    assert len(commands) == 2
    assert commands[1] in (README.parent / ".ci" / "run").read_text()
