"""The scenarios shipped with slam5g as package data (``slam5g/scenarios/<name>.toml``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from slam5g.model.documents import load_toml
from slam5g.model.fields import FormatError
from slam5g.model.scenario import Scenario, parse_scenario
from slam5g.phy.config import phy_config


def shipped_names() -> tuple[str, ...]:
    """Names of the shipped scenarios (``paper``, ``kim2020``)."""
    folder = resources.files("slam5g") / "scenarios"
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A scenario by shipped name or by TOML path.

    A string without a path separator or ``.toml`` suffix is looked up among the shipped names.
    """
    text = str(name_or_path)
    if "/" not in text and not text.endswith(".toml"):
        if text not in shipped_names():
            raise FormatError(
                "argument", "SCENARIO", repr(text), f"a TOML file or one of {', '.join(shipped_names())}"
            )
        with resources.as_file(resources.files("slam5g") / "scenarios" / f"{text}.toml") as path:
            return checked(parse_scenario(load_toml(path), f"{text}.toml"), f"{text}.toml")
    return checked(parse_scenario(load_toml(text), text), text)


def checked(scenario: Scenario, file: str) -> Scenario:
    """The scenario, once the tables that upper floors resolve are valid too (its ``[phy]``)."""
    phy_config(scenario, file)
    return scenario
