"""The import contract (DESIGN.md): one namespace, and layers that never import upward.

Bottom to top: ``systems`` -> ``planners`` | ``analysis`` (independent of each other)
-> ``hw`` -> ``diagrams``. Every import of the package's own modules is absolute and
under ``modelfirst.``; no module imports another's private names or private modules;
scenario modules do not import each other (the registry imports them by name)."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LEVEL = {"systems": 0, "planners": 1, "analysis": 1, "hw": 2, "diagrams": 3}
OURS = ("modelfirst", *LEVEL)


def imports():
    """(file, line, layer of the file, imported module, imported names) for every import."""
    for top in LEVEL:
        for path in sorted((ROOT / top).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    for alias in node.names:
                        yield path, node.lineno, top, alias.name, (), 0
                elif isinstance(node, ast.ImportFrom):
                    names = tuple(alias.name for alias in node.names)
                    yield path, node.lineno, top, node.module or "", names, node.level


def where(path, line):
    return f"{path.relative_to(ROOT)}:{line}"


def test_every_own_import_is_absolute_under_modelfirst():
    bad = [
        f"{where(path, line)}: {'.' * level}{module}"
        for path, line, _, module, _, level in imports()
        if level > 0 or (module.split(".")[0] in OURS and not module.startswith("modelfirst."))
    ]
    assert not bad, "imports outside the modelfirst namespace:\n" + "\n".join(bad)


def test_no_layer_imports_upward_or_across():
    bad = []
    for path, line, top, module, _, _ in imports():
        parts = module.split(".")
        if parts[0] != "modelfirst" or len(parts) < 2 or parts[1] == top:
            continue
        if LEVEL[parts[1]] >= LEVEL[top]:
            bad.append(f"{where(path, line)}: {top} imports {module}")
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_no_private_module_or_name_is_imported_across_modules():
    bad = []
    for path, line, _, module, names, _ in imports():
        if not module.startswith("modelfirst."):
            continue
        private_module = any(part.startswith("_") for part in module.split("."))
        private_names = [name for name in names if name.startswith("_")]
        if private_module or private_names:
            bad.append(f"{where(path, line)}: {module} {private_names}")
    assert not bad, "private names used across modules:\n" + "\n".join(bad)


def test_scenario_modules_do_not_import_each_other():
    bad = [
        f"{where(path, line)}: {module}"
        for path, line, _, module, _, _ in imports()
        if module.startswith("modelfirst.diagrams.scenarios")
    ]
    assert not bad, "scenario modules are imported by the registry only:\n" + "\n".join(bad)


@pytest.mark.parametrize("argv", [["--help"], ["list"], ["list", "--json"]])
def test_help_and_list_import_no_drake(argv):
    probe = (
        "import sys\n"
        "from modelfirst.diagrams.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "heavy = ('pydrake', 'matplotlib', 'scipy', 'ompl')\n"
        "print('HEAVY', sorted(m for m in heavy if m in sys.modules))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "HEAVY []"


def test_every_scenario_module_registers_exactly_its_catalogue_entries():
    from modelfirst.diagrams.catalog import SCENARIOS
    from modelfirst.diagrams.registry import get_scenario

    for entry in SCENARIOS:
        scenario = get_scenario(entry.name)
        assert callable(scenario.fn), entry.name
        assert (scenario.loop is not None) == entry.analyze, entry.name
    modules = {entry.module for entry in SCENARIOS}
    on_disk = {p.stem for p in (ROOT / "diagrams" / "scenarios").glob("*.py")} - {"__init__"}
    assert modules == on_disk


def test_the_catalogue_benchmarks_are_the_registered_ones():
    from modelfirst.diagrams.benchmarks import benchmarks
    from modelfirst.diagrams.catalog import BENCHMARKS

    assert set(benchmarks()) == set(BENCHMARKS)
