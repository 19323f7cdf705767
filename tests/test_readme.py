"""The README's Python examples run as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_examples_run(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    for block in blocks:  # later blocks reuse names (np) from earlier ones
        exec(compile(block, str(README), "exec"), namespace)
    assert "final pose" in capsys.readouterr().out
    assert namespace["xdot"].shape == (1000, 4)
    assert namespace["A"][3, 1] > 0  # upright cart-pole is unstable
    assert namespace["report"]["stable"] is True
    assert namespace["report"]["margins"]["phase_deg"] >= 60.0  # LQR guarantee


def test_quick_start_has_exactly_two_commands_and_ci_runs_the_second():
    text = README.read_text()
    block = re.search(r"## Quick start.*?```\n(.*?)```", text, flags=re.S).group(1)
    commands = [line for line in block.splitlines() if line.strip()]
    assert len(commands) == 2
    assert commands[1] in (README.parent / ".ci" / "run").read_text()
