"""Readers fuzzed with hypothesis: any malformed input raises FormatError, nothing else."""

import tomllib
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slam5g.model.fields import FormatError
from slam5g.model.likelihood_file import parse_likelihood
from slam5g.model.measurements import measurements_to_dict, parse_measurements, read_measurements
from slam5g.model.scenario import parse_scenario, read_scenario
from slam5g.model.simulate import seed_stream, simulate
from slam5g.results import parse_result

ROOT = Path(__file__).resolve().parents[2]
KIM = ROOT / "slam5g" / "scenarios" / "kim2020.toml"
SCENARIO = tomllib.loads(KIM.read_text())
MEASUREMENTS = measurements_to_dict(simulate(replace(read_scenario(KIM), steps=2), seed_stream(0, 0)))
LIKELIHOOD = {"format": "slam5g-likelihood/1", "likelihood": SCENARIO["likelihood"]}


def _result_doc():
    from slam5g.backend.estimate import attach_truth
    from slam5g.backend.filtering import filter_known_vehicle
    from slam5g.frontend.params import PmbmParams
    from slam5g.model.measurements import parse_measurements
    from slam5g.results import estimate_to_dict

    m = parse_measurements(MEASUREMENTS, "m.json")
    params = PmbmParams.from_config(read_scenario(KIM).estimator, "specular")
    estimate = filter_known_vehicle(m, params, m.truth.trajectory)
    return estimate_to_dict(attach_truth(estimate, m.truth, None))


RESULT = _result_doc()

values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=6)
    | st.sampled_from(["SM", "MR", "VR", "SP", "BS", "clutter", "MR:1", "SP:0", "slam5g-scenario/1"]),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))


def _mutate(doc, data):
    import copy

    doc = copy.deepcopy(doc)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = list(_paths(doc))
        path = data.draw(st.sampled_from(paths))
        if not path:
            continue
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        action = data.draw(st.sampled_from(["replace", "delete", "grow"]))
        if action == "replace":
            parent[path[-1]] = data.draw(values)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent[path[-1]], list):
            parent[path[-1]].append(data.draw(values))
        elif isinstance(parent[path[-1]], dict):
            parent[path[-1]][data.draw(st.text(max_size=6))] = data.draw(values)
    return doc


FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize(
    ("parse", "valid"),
    [
        (parse_scenario, SCENARIO),
        (parse_measurements, MEASUREMENTS),
        (parse_likelihood, LIKELIHOOD),
        (parse_result, RESULT),
    ],
    ids=["scenario", "measurements", "likelihood", "result"],
)
@FUZZ
@given(data=st.data())
def test_mutated_documents_raise_only_format_errors(parse, valid, data):
    doc = _mutate(valid, data)
    try:
        parse(doc, "fuzz")
    except FormatError as e:
        assert str(e).startswith("fuzz") and "expected" in str(e)


@pytest.mark.parametrize("parse", [parse_scenario, parse_measurements, parse_likelihood, parse_result])
@FUZZ
@given(doc=values)
def test_arbitrary_values_raise_only_format_errors(parse, doc):
    with pytest.raises(FormatError):
        parse(doc, "fuzz")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(content=st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_arbitrary_file_content_raises_only_format_errors(tmp_path, content):
    for name, read in (("f.json", read_measurements), ("f.toml", read_scenario)):
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(FormatError):
            read(path)
