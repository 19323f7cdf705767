"""The distribution installs one import package, ``modelfirst``, holding every module of
the folders the design card fixes at the repository root."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("systems", "analysis", "planners", "hw", "diagrams")


def test_the_wheel_holds_only_modelfirst_and_every_module(tmp_path):
    source = tmp_path / "source"
    shutil.copytree(
        ROOT,
        source,
        ignore=shutil.ignore_patterns(".git", ".venv", "build", "*.egg-info", "__pycache__"),
    )
    build = [
        sys.executable,
        "-c",
        "import sys; from setuptools import build_meta; print(build_meta.build_wheel(sys.argv[1]))",
        str(tmp_path / "dist"),
    ]
    done = subprocess.run(build, cwd=source, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    wheel = tmp_path / "dist" / done.stdout.split()[-1]
    names = zipfile.ZipFile(wheel).namelist()
    assert {name.split("/")[0] for name in names} == {"modelfirst", "modelfirst-0.1.0.dist-info"}
    modules = {name for name in names if name.endswith(".py")}
    expected = {"modelfirst/__init__.py"} | {
        "modelfirst/" + path.relative_to(ROOT).as_posix()
        for folder in FOLDERS
        for path in (ROOT / folder).rglob("*.py")
    }
    assert modules == expected
    entry_points = zipfile.ZipFile(wheel).read("modelfirst-0.1.0.dist-info/entry_points.txt")
    assert b"modelfirst = modelfirst.diagrams.cli:main" in entry_points
