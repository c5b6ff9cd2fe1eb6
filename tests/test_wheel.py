"""The wheel and the sdist carry the code and the data; a plain (non-editable) install loads a map.

Builds with setuptools' PEP 517 hooks in a copy of the project (so no build/ folder lands in the
tree), then installs the wheel with ``pip --target`` and imports it under ``python -S``, which
skips the .pth files that point an editable install back at this checkout.
"""

import shutil
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ("mjnav/assets/maps/09x09-training.jsonl", "mjnav/assets/maps/ATTRIBUTION.md",
        "mjnav/assets/presets/smoke.toml", "mjnav/assets/presets/paper.toml",
        "mjnav/assets/paper_results.json")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(wheel path, sdist path) built from a copy of the project."""
    work = tmp_path_factory.mktemp("build")
    src = work / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for folder in ("mjnav", "assets"):
        shutil.copytree(ROOT / folder, src / folder,
                        ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    out = work / "dist"
    for hook in ("build_sdist", "build_wheel"):  # One process each: setuptools keeps state.
        result = subprocess.run([sys.executable, "-c", "import sys; from setuptools import "
                                 f"build_meta; build_meta.{hook}(sys.argv[1])", str(out)],
                                cwd=src, capture_output=True, text=True)
        assert result.returncode == 0, result.stderr[-3000:]
    (wheel,), (sdist,) = out.glob("*.whl"), out.glob("*.tar.gz")
    return wheel, sdist


def test_the_wheel_holds_every_module_and_the_data(built):
    wheel, _ = built
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in DATA:
        assert path in names, path
    assert sum(n.startswith("mjnav/assets/textures/") and n.endswith(".png") for n in names) >= 4
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "mjnav").rglob("*.py")}
    assert modules <= names, sorted(modules - names)  # A subpackage missing from pyproject's list.


def test_the_sdist_holds_the_top_level_assets(built):
    _, sdist = built
    names = {n.split("/", 1)[1] for n in tarfile.open(sdist).getnames() if "/" in n}
    for path in ("assets/maps/09x09-training.jsonl", "assets/presets/smoke.toml",
                 "assets/paper_results.json", "mjnav/world/maps.py", "pyproject.toml"):
        assert path in names, path


def test_a_non_editable_install_loads_map_127_and_a_preset(built, tmp_path):
    wheel, _ = built
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-index", "--target", str(target), str(wheel)], check=True)
    probe = ("import sys; sys.path[:0] = sys.argv[1:]; import mjnav, mjnav.world.maps as m; "
             "from mjnav.experiments.preset import load_preset; "
             "print(mjnav.__file__); print(m.load('09x09-training', 127).shape); "
             "print(load_preset('smoke').name)")
    result = subprocess.run([sys.executable, "-S", "-c", probe, str(target),
                             sysconfig.get_paths()["purelib"]], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    where, shape, preset = result.stdout.split("\n")[:3]
    assert Path(where).is_relative_to(target)  # Not this checkout.
    assert shape == "(9, 9)" and preset == "smoke"
