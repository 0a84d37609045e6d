"""A scenario's ``[raytrace] scene`` resolves from the scenario file's folder, not the working
folder, and a missing scene file is one error naming the scenario file (docs/raytrace.md §Scene
files)."""

from __future__ import annotations

from pathlib import Path

import pytest

from slam5g.catalog import load_scenario
from slam5g.model.fields import FormatError
from slam5g.model.scenario import read_scenario
from slam5g.phy.raytrace import raytrace_config

PAPER = Path(__file__).parents[2] / "slam5g" / "scenarios" / "paper.toml"


def scenario_with_scene(folder: Path, scene: str) -> Path:
    folder.mkdir(parents=True)
    path = folder / "town.toml"
    path.write_text(PAPER.read_text() + f'\n[raytrace]\nscene = "{scene}"\n')
    return path


@pytest.mark.parametrize("read", [read_scenario, load_scenario])
def test_a_relative_scene_resolves_from_the_scenario_folder(tmp_path, monkeypatch, read):
    path = scenario_with_scene(tmp_path / "scenarios", "scenes/town.xml")
    (tmp_path / "scenarios" / "scenes").mkdir()
    (tmp_path / "scenarios" / "scenes" / "town.xml").write_text("<scene version='2.1.0'/>")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    config = raytrace_config(read(str(path)))
    assert Path(config.scene) == tmp_path / "scenarios" / "scenes" / "town.xml"


def test_an_absolute_scene_is_kept(tmp_path):
    scene = tmp_path / "abs.xml"
    scene.write_text("<scene version='2.1.0'/>")
    config = raytrace_config(read_scenario(scenario_with_scene(tmp_path / "s", str(scene))))
    assert config.scene == str(scene)


def test_a_missing_scene_names_the_scenario_file(tmp_path, monkeypatch):
    path = scenario_with_scene(tmp_path / "scenarios", "none.xml")
    (tmp_path / "none.xml").write_text("<scene version='2.1.0'/>")  # in the working folder: not used
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FormatError) as e:
        raytrace_config(load_scenario(str(path)))
    message = str(e.value)
    assert message.startswith(f"{path}: raytrace, scene: found 'none.xml'")
    assert str(tmp_path / "scenarios" / "none.xml") in message and len(message.splitlines()) == 1
