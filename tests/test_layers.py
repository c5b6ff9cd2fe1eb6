"""The package's import layers (pyproject.toml's import-linter contracts) hold, and break when an
import climbs a layer."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _lint(package_parent: Path, config: Path) -> subprocess.CompletedProcess:
    # lint-imports reads the sources statically (grimp); PYTHONPATH picks which copy it reads.
    lint = Path(sys.executable).with_name("lint-imports")
    return subprocess.run([str(lint if lint.exists() else shutil.which("lint-imports")), "--config", str(config),
                           "--no-cache"],
                          capture_output=True, text=True, cwd=package_parent,
                          env={"PYTHONPATH": str(package_parent), "PATH": "/usr/bin:/bin"})


def _lint_copy(tmp_path: Path, edit=None) -> subprocess.CompletedProcess:
    copy = tmp_path / "src"
    shutil.copytree(ROOT / "mjnav", copy / "mjnav", ignore=shutil.ignore_patterns("__pycache__"))
    if edit is not None:
        edit(copy / "mjnav")
    return _lint(copy, ROOT / "pyproject.toml")


def test_the_layers_hold(tmp_path):
    result = _lint_copy(tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "5 kept, 0 broken" in result.stdout


def test_an_import_that_climbs_a_layer_breaks_the_contract(tmp_path):
    def climb(pkg: Path):  # The world importing the command line: a cycle through every layer.
        maze = pkg / "world" / "maze.py"
        maze.write_text(maze.read_text() + "\n\ndef _bad():\n    from mjnav import cli  # noqa: F401\n")

    result = _lint_copy(tmp_path, climb)
    assert result.returncode != 0
    assert "BROKEN" in result.stdout and "mjnav.world.maze -> mjnav.cli" in result.stdout


def test_a_train_module_importing_its_supervisor_breaks_the_train_contract(tmp_path):
    def climb(pkg: Path):
        learner = pkg / "train" / "learner.py"
        learner.write_text(learner.read_text() + "\n\ndef _bad():\n    from mjnav.train import supervisor  # noqa: F401\n")

    result = _lint_copy(tmp_path, climb)
    assert result.returncode != 0
    assert "mjnav.train.learner -> mjnav.train.supervisor" in result.stdout
