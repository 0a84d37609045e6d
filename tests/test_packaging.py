"""One import root: the distribution installs the top-level name ``slam5g`` and nothing else, and
what ``import slam5g...`` loads does not depend on the working directory or ``PYTHONPATH``."""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("model", "phy", "frontend", "factors", "backend")
MODULES = (
    "slam5g",
    "slam5g.model.channel",
    "slam5g.frontend.pmbm",
    "slam5g.factors",
    "slam5g.backend.estimate",
)
PROBE = (
    "import importlib, json\n"
    f"print(json.dumps({{m: importlib.import_module(m).__file__ for m in {MODULES!r}}}))"
)


def _top_level(name: str) -> str:
    return name.replace("\\", "/").split("/")[0]


def test_every_package_has_an_init():
    for folder in ("slam5g", *SUBPACKAGES):
        assert (ROOT / folder / "__init__.py").is_file(), folder


def test_the_installed_distribution_has_one_top_level_name():
    files = metadata.files("slam5g") or []
    # ../../bin/slam5g is the console script; an editable install adds its own finder module
    # (``__editable__*``, and its byte code in ``__pycache__``)
    installed = [str(f) for f in files if not str(f).startswith("..")]
    editable = {_top_level(n) for n in installed if Path(n).name.startswith("__editable__")}
    names = {_top_level(n) for n in installed if not Path(n).name.startswith("__editable__")}
    info = f"slam5g-{metadata.version('slam5g')}.dist-info"
    assert names == ({info} if editable else {"slam5g", info})
    for finder in (n for n in editable if n.endswith(".py")):  # the editable install's mapping
        text = (Path(metadata.distribution("slam5g").locate_file(finder))).read_text()
        mapping = ast.literal_eval(text.split("MAPPING: dict[str, str] = ", 1)[1].split("\n", 1)[0])
        assert set(mapping) == {"slam5g", *(f"slam5g.{s}" for s in SUBPACKAGES)}


def _plant_shadows(folder: Path) -> None:
    """A user's own ``model.py`` and foreign ``frontend`` and ``factors`` packages."""
    (folder / "model.py").write_text("raise ImportError('the planted model.py was imported')\n")
    for name in ("frontend", "factors", "backend"):
        (folder / name).mkdir()
        (folder / name / "__init__.py").write_text(f"raise ImportError('the planted {name} was imported')\n")


def _probe(cwd: Path, pythonpath: list[Path]) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(str(p) for p in pythonpath)}
    done = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _expected_origin(files: dict[str, str]) -> None:
    pkg = Path(files["slam5g"]).parent
    for module, path in files.items():
        folder = module.split(".")[1] if "." in module else "slam5g"
        assert folder in Path(path).parts, (module, path)
        assert Path(path).resolve().is_relative_to(pkg.parent.resolve()), (module, path, pkg)


def test_planted_shadows_do_not_change_what_is_imported(tmp_path):
    _plant_shadows(tmp_path)
    elsewhere = _probe(tmp_path, [tmp_path])
    _expected_origin(elsewhere)
    assert not any(Path(p).is_relative_to(tmp_path) for p in elsewhere.values())


def test_the_repository_root_imports_the_same_code(tmp_path):
    """From the repository root (pytest's rootdir, a REPL) the source folders are found."""
    _plant_shadows(tmp_path)
    files = _probe(ROOT, [tmp_path])
    _expected_origin(files)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    source = out / "source"  # setuptools builds in the tree it is given: a copy keeps the clone clean
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".*", "build", "*.egg-info", "slam5g-out"))
    done = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(out), str(source)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    (path,) = out.glob("slam5g-*.whl")
    return path


def test_the_wheel_holds_only_slam5g(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = {_top_level(n) for n in z.namelist()}
        top_level = [n for n in z.namelist() if n.endswith("top_level.txt")]
        assert all(z.read(n).decode().split() == ["slam5g"] for n in top_level)
        packaged = set(z.namelist())
    assert names == {"slam5g", wheel.name.split("-py3")[0].replace(".whl", "") + ".dist-info"}
    for sub in SUBPACKAGES:
        assert f"slam5g/{sub}/__init__.py" in packaged
    assert "slam5g/scenarios/paper.toml" in packaged


@pytest.mark.parametrize("cwd", ["elsewhere", "root"])
def test_a_plain_install_imports_from_itself(wheel, tmp_path, cwd):
    """The non-editable layout (the wheel unpacked into a folder on the path), run elsewhere and
    in the repository root, where the source folder ``slam5g/`` comes first on the path."""
    target = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(target)
    shadows = tmp_path / "shadows"
    shadows.mkdir()
    _plant_shadows(shadows)
    files = _probe(tmp_path if cwd == "elsewhere" else ROOT, [shadows, target])
    _expected_origin(files)
    if cwd == "elsewhere":
        assert all(Path(p).is_relative_to(target) for p in files.values()), files
