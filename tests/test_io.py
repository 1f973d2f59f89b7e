"""The bottom I/O module: atomic writes, the JSON rule for non-finite numbers, the CSV reader, TOML."""

from __future__ import annotations

import json
import math
import os
import pickle
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from smcilc.cosim import io


def _strict(text: str):
    """Parse JSON refusing the NaN/Infinity literals (as jq or a browser would)."""
    def refuse(name):
        raise ValueError(f"non-standard JSON literal {name}")
    return json.loads(text, parse_constant=refuse)


# ------------------------------------------------------------------------------------------ atomic writes


def test_a_failing_block_leaves_the_old_file_and_no_temporary_file(tmp_path):
    target = tmp_path / "out" / "result.json"
    io.write_text_atomic(target, "old\n")
    with pytest.raises(RuntimeError, match="disk on fire"), io.atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp != target
        tmp.write_text("half of the new cont", encoding="utf-8")
        raise RuntimeError("disk on fire")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in target.parent.iterdir()) == ["result.json"]
    with pytest.raises(TypeError, match="cannot write object as JSON"):
        io.write_json(target, {"a": object()})  # encoding fails before anything is written
    assert target.read_text() == "old\n" and len(list(target.parent.iterdir())) == 1


_KILLED_WRITER = """
import sys
from smcilc.cosim.io import atomic_path
with atomic_path(sys.argv[1]) as tmp, open(tmp, "w") as fh:
    fh.write("new " * 50000)
    fh.flush()
    print(tmp, flush=True)
    sys.stdin.readline()  # blocks until the parent kills this process
    fh.write("end")
"""


def test_a_writer_killed_mid_file_never_leaves_a_half_file(tmp_path):
    target = tmp_path / "manifest.json"
    target.write_text("old")
    child = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(target)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    partial = Path(child.stdout.readline().strip())
    assert partial.stat().st_size == 200000  # the half-written content exists, under the temporary name only
    child.send_signal(signal.SIGKILL)
    child.communicate()
    assert target.read_text() == "old"
    assert partial.name.startswith(".manifest.json.") and partial.name.endswith(".partial")


def test_atomic_write_syncs_the_file_and_its_folder(tmp_path, monkeypatch):
    synced = []
    real = os.fsync

    def recording(fd):
        st = os.fstat(fd)
        synced.append((st.st_dev, st.st_ino))
        return real(fd)

    monkeypatch.setattr(io.os, "fsync", recording)
    target = io.write_text_atomic(tmp_path / "a.txt", "x")
    monkeypatch.undo()
    inode = lambda p: (os.stat(p).st_dev, os.stat(p).st_ino)  # noqa: E731 - the rename keeps the inode
    assert synced == [inode(target), inode(tmp_path)] and oct(target.stat().st_mode & 0o777) == "0o644"
    synced.clear()
    monkeypatch.setattr(io.os, "fsync", recording)
    with io.atomic_path(tmp_path / "probe", durable=False) as tmp:
        tmp.write_bytes(b"p")
    assert synced == [] and (tmp_path / "probe").read_bytes() == b"p"


def test_sha256_file(tmp_path):
    path = tmp_path / "f.bin"
    path.write_bytes(b"abc")  # FIPS 180-2 test vector
    assert io.sha256_file(path) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


# ------------------------------------------------------------------------------------------------- JSON


def test_json_rule_round_trips_non_finite_numbers_and_numpy_values(tmp_path):
    data = {"inf": math.inf, "neg": np.float64(-np.inf), "nan": np.float32("nan"), "missing": None,
            "f32": np.float32(1.5), "i64": np.int64(-3), "flag": np.bool_(True), "pair": (1, 2.5),
            "matrix": np.array([[1.0, np.inf], [np.nan, -np.inf]]), "ints": np.arange(3), 7: "key",
            "path": Path("a/b.csv")}
    text = io.dumps(data, indent=None)
    assert text == ('{"inf": "inf", "neg": "-inf", "nan": "nan", "missing": null, "f32": 1.5, "i64": -3, '
                    '"flag": true, "pair": [1, 2.5], "matrix": [[1.0, "inf"], ["nan", "-inf"]], "ints": [0, 1, 2], '
                    '"7": "key", "path": "a/b.csv"}')
    _strict(text)
    back = io.read_json(io.write_json(tmp_path / "d.json", data))
    assert back["inf"] == math.inf and back["neg"] == -math.inf and math.isnan(back["nan"])
    assert back["missing"] is None  # a missing value stays distinct from infinity
    assert back["matrix"][0] == [1.0, math.inf] and math.isnan(back["matrix"][1][0])
    assert back["matrix"][1][1] == -math.inf and back["i64"] == -3 and back["flag"] is True
    assert (tmp_path / "d.json").read_text().endswith("}\n")
    assert io.loads(io.dumps(np.float64(1e-300))) == 1e-300 and io.dumps(0.1) == repr(0.1)


@pytest.mark.parametrize("bad", [1 + 2j, {1, 2}, object(), np.complex128(1j)])
def test_json_refuses_values_it_has_no_rule_for(bad):
    with pytest.raises(TypeError, match="cannot write .* as JSON"):
        io.dumps({"x": [bad]})


@pytest.mark.parametrize(("text", "needle"), [
    (None, "d.json: file is missing"),
    (b'{"a": 1,\n "b": }', r"d.json: not readable JSON \(Expecting value: line 2 column 7"),
    (b'{"a": "\xe9"}', r"d.json: file is not UTF-8 text \(byte 0xe9 at offset 7\)"),
])
def test_read_json_errors_name_the_file_and_the_line(tmp_path, text, needle):
    if text is not None:
        (tmp_path / "d.json").write_bytes(text)
    with pytest.raises(io.FileFormatError, match=needle):
        io.read_json(tmp_path / "d.json")


# -------------------------------------------------------------------------------------------------- CSV


def test_csv_reader_parses_columns_on_request(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("\ufeffk, rms ,note,opt\n0,1.5,a,\n\n1,inf,b,nan\n 2 ,-2e-3,c,4\n")  # BOM, blank row, spaces
    table = io.read_csv(path, ("k", "rms"))
    assert table.header == ("k", "rms", "note", "opt") and table.lines == (2, 4, 5)
    assert table.integers("k").tolist() == [0, 1, 2] and table.strings("note") == ["a", "b", "c"]
    np.testing.assert_array_equal(table.floats("rms"), [1.5, math.inf, -2e-3])
    np.testing.assert_array_equal(table.floats("opt", missing=True), [np.nan, np.nan, 4.0])
    assert io.read_csv(path, ("k", "rms", "note", "opt"), exact=True).rows == table.rows


@pytest.mark.parametrize(("content", "read", "needle"), [
    (None, lambda t: t, "m.csv: file is missing$"),
    (b"", lambda t: t, r"m.csv: file is empty \(a header row is required\)$"),
    (b"a\n\xff\n", lambda t: t, r"m.csv: file is not UTF-8 text \(byte 0xff at offset 2\)$"),
    (b"a\n" + b"x" * 200_000 + b"\n", lambda t: t, r"m.csv, line 2: not readable CSV \(field larger than"),
    (b"a,b\n1,2\n3\n", lambda t: t, r"m.csv, line 3: expected 2 fields, found 1$"),
    (b"a,a\n1,2\n", lambda t: t, r"m.csv, line 1: duplicate column\(s\) 'a'$"),
    (b"a,b\n1,2\n", lambda t: t.floats("c"), r"m.csv: no column 'c'; available columns: 'a', 'b'$"),
    (b"<script>,b\n1,2\n", lambda t: t.floats("c"), "m.csv: no column 'c'; the header row has 2 field"),
    (b"a,b\n1,2\n3,<script>\n", lambda t: t.floats("b"), r"m.csv, line 3, column 2 \('b'\): not a number$"),
    (b"a,b\n1,2\n3,nan\n", lambda t: t.floats("b"), r"m.csv, line 3, column 2 \('b'\): value is not finite \(nan\)$"),
    (b"a,b\n1,inf\n", lambda t: t.floats("b", finite=True), r"m.csv, line 2, column 2 \('b'\): value is not finite"),
    (b"a,b\n1, \n", lambda t: t.floats("b"), r"m.csv, line 2, column 2 \('b'\): empty$"),
    (b"a,b\n1.5,2\n", lambda t: t.integers("a"), r"m.csv, line 2, column 1 \('a'\): not an integer$"),
    (b"a,b\n1,2\n4,x\n", lambda t: t.array(), r"m.csv, line 3, column 2 \('b'\): not a number$"),
])
def test_csv_reader_errors_name_the_file_row_and_column(tmp_path, content, read, needle):
    path = tmp_path / "m.csv"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(io.FileFormatError, match=needle) as exc:
        read(io.read_csv(path))
    assert "<script>" not in str(exc.value) and "\n" not in str(exc.value)  # never a cell's content
    again = pickle.loads(pickle.dumps(exc.value))  # crosses process boundaries (worker, Dask) intact
    assert str(again) == str(exc.value) and (again.line, again.column) == (exc.value.line, exc.value.column)


@pytest.mark.parametrize(("columns", "exact", "needle"), [
    (("a", "c"), False, r"m.csv: missing column\(s\) 'c'; available columns: 'a', 'b'$"),
    (("b", "a"), True, r"m.csv, line 1: expected the header b,a, found 'a', 'b'$"),
])
def test_csv_reader_checks_the_header(tmp_path, columns, exact, needle):
    path = tmp_path / "m.csv"
    path.write_text("a,b\n1,2\n")
    with pytest.raises(io.FileFormatError, match=needle):
        io.read_csv(path, columns, exact=exact)


def test_csv_reader_refuses_a_file_over_the_limit_before_reading_it(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("a\n1\n")
    with pytest.raises(io.FileFormatError, match=r"m.csv: file has 4 bytes, more than the limit 3$"):
        io.read_csv(path, max_bytes=3)


# ------------------------------------------------------------------------------------------------- TOML


def test_toml_errors_name_the_file_and_the_line(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('name = "x"\ntrials = = 3\n')
    with pytest.raises(io.FileFormatError, match=r"s.toml: not valid TOML \(.*at line 2, column 10\)"):
        io.read_toml(path, "scenario")
    path.write_text('name = "x"\ntrials = 3\n')
    assert io.read_toml(path) == {"name": "x", "trials": 3}
    with pytest.raises(io.FileFormatError, match=r"nope.toml: scenario is missing$"):
        io.read_toml(tmp_path / "nope.toml", "scenario")
    assert io.toml_value("[1, 2.5]") == [1, 2.5]
    with pytest.raises(ValueError, match="not a TOML value"):
        io.toml_value("lyapunov")
