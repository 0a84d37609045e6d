"""The scenarios shipped with slam5g as package data (``slam5g/scenarios/<name>.toml``), and the
likelihood tables calibrated on them (``slam5g/scenarios/likelihood/<name>.toml``, each with its
report ``<name>-calibration-report.json``; docs/calibration.md §The paper scenario's table)."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path

from slam5g.model.documents import load_toml
from slam5g.model.fields import FormatError
from slam5g.model.likelihood_file import LikelihoodTable, parse_likelihood_file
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
            scenario = parse_scenario(load_toml(path), f"{text}.toml")
            return checked(replace(scenario, file=str(path)), f"{text}.toml")
    return checked(replace(parse_scenario(load_toml(text), text), file=text), text)


def checked(scenario: Scenario, file: str) -> Scenario:
    """The scenario, once the tables that upper floors resolve are valid too (its ``[phy]``)."""
    phy_config(scenario, file)
    return scenario


def shipped_tables() -> tuple[str, ...]:
    """Names of the shipped calibrated likelihood tables (``paper``)."""
    folder = resources.files("slam5g") / "scenarios" / "likelihood"
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")))


def likelihood_document(name_or_path: str | Path) -> tuple[dict, str]:
    """The TOML document of a likelihood table given by shipped name (the scenario it was
    calibrated on) or by path, and the file name its errors cite."""
    text = str(name_or_path)
    if "/" not in text and not text.endswith(".toml"):
        if text not in shipped_tables():
            raise FormatError(
                "argument",
                "--likelihood-table",
                repr(text),
                f"a TOML file or one of {', '.join(shipped_tables())}",
            )
        source = resources.files("slam5g") / "scenarios" / "likelihood" / f"{text}.toml"
        return tomllib.loads(source.read_text(encoding="utf-8")), f"{text}.toml"
    return dict(load_toml(text)), text


def load_likelihood_table(name_or_path: str | Path) -> LikelihoodTable:
    """A likelihood table by shipped name or by TOML path, validated."""
    doc, file = likelihood_document(name_or_path)
    return LikelihoodTable(*parse_likelihood_file(doc, file), file)
