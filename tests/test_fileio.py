"""Append-only JSONL logs survive a kill mid-append; atomic writes leave no partial file."""

import json

import numpy as np

from maroesl_jax import fileio


def test_read_jsonl_skips_a_cut_line_and_a_missing_file(tmp_path):
    path = tmp_path / "log.jsonl"
    assert fileio.read_jsonl(path) == []
    path.write_text('{"a": 1}\n\n{"a": 2}\n{"a": 3, "b"')
    assert fileio.read_jsonl(path) == [{"a": 1}, {"a": 2}]


def test_append_after_a_cut_line_keeps_the_new_record(tmp_path):
    path = tmp_path / "log.jsonl"
    fileio.append_jsonl(path, {"a": 1})
    with open(path, "a") as f:
        f.write('{"a": 2, "b')  # killed mid-append
    fileio.append_jsonl(path, {"a": 3})
    fileio.append_jsonl(path, {"a": 4})
    assert fileio.read_jsonl(path) == [{"a": 1}, {"a": 3}, {"a": 4}]
    assert path.read_text() == '{"a": 1}\n{"a": 2, "b\n{"a": 3}\n{"a": 4}\n'  # no blank lines


def test_clean_appends_write_one_line_each(tmp_path):
    path = tmp_path / "log.jsonl"
    for i in range(3):
        fileio.append_jsonl(path, {"i": i})
    assert path.read_text() == '{"i": 0}\n{"i": 1}\n{"i": 2}\n'


def test_atomic_writes_replace_whole_files(tmp_path):
    path = tmp_path / "x.json"
    fileio.atomic_write_json(path, {"v": np.float32(1.5), "w": np.arange(2)})
    assert json.loads(path.read_text()) == {"v": 1.5, "w": [0, 1]}
    fileio.atomic_write_text(path, "{}")
    assert path.read_text() == "{}"
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]  # no temp files left behind
