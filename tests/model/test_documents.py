"""What the readers take as a file: regular, UTF-8 (a BOM allowed), each key once (issue 16, item 9)."""

import json
import os
import threading
from pathlib import Path

import pytest

from slam5g.model.documents import load_document, load_json, load_toml
from slam5g.model.fields import FormatError
from slam5g.model.scenario import read_scenario

PAPER = Path(__file__).resolve().parents[2] / "slam5g" / "scenarios" / "paper.toml"


def test_a_byte_order_mark_is_allowed(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_bytes(b"\xef\xbb\xbf" + PAPER.read_bytes())
    assert read_scenario(toml) == read_scenario(PAPER)
    doc = tmp_path / "d.json"
    doc.write_bytes(b"\xef\xbb\xbf" + json.dumps({"a": 1}).encode())
    assert load_json(doc) == {"a": 1}


def test_a_key_given_twice_is_refused(tmp_path):
    doc = tmp_path / "d.json"
    doc.write_text('{"format": "slam5g-measurements/1", "dt": 0.5, "dt": 5.0}')
    with pytest.raises(FormatError, match=r"d.json: found malformed JSON, .*the key 'dt' is given twice"):
        load_json(doc)
    toml = tmp_path / "s.toml"
    toml.write_text("dt = 0.5\ndt = 5.0\n")
    with pytest.raises(FormatError, match=r"s.toml: found malformed TOML"):
        load_toml(toml)


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)
    result: list[BaseException | None] = []

    def read() -> None:
        try:
            load_document(fifo)
            result.append(None)
        except FormatError as e:
            result.append(e)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout=5)
    assert not reader.is_alive(), "reading a FIFO blocked"
    assert str(result[0]) == f"{fifo}: found a FIFO, expected a regular file"


def test_a_folder_and_bad_bytes_are_refused(tmp_path):
    with pytest.raises(FormatError, match=r"found a folder, expected a regular file"):
        load_toml(tmp_path)
    bad = tmp_path / "s.toml"
    bad.write_bytes(b'name = "\xff"\n')
    with pytest.raises(FormatError, match=r"s.toml: found the byte 0xff at offset 8, expected UTF-8 text"):
        load_toml(bad)


def test_json_nested_too_deeply_names_the_file(tmp_path):
    deep = tmp_path / "d.json"
    deep.write_text("[" * 100_000)
    with pytest.raises(FormatError, match=r"d.json: found JSON nested too deeply"):
        load_json(deep)


def test_a_failed_write_names_the_file_not_its_temporary(tmp_path):
    from slam5g.model.documents import write_atomic

    target = tmp_path / "no" / "such" / "m.json"
    with pytest.raises(OSError) as error:
        write_atomic(target, "{}")
    assert error.value.filename == str(target) and ".tmp" not in str(error.value)
