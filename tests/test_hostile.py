"""The hostile-input corpus: scenarios, archives, model descriptions and faulty FMUs built here, each run
through ``smcilc run`` (in this process: the FMU runs in its worker), checking

- the exit status (2 bad input, 3 the plant failed; never 0 for a faulty FMU, never 1 or 4),
- one line on stderr naming the culprit (file, key, variable, signal, trial and sample), no traceback,
- nothing written outside ``--out`` (the working folder and the inputs are unchanged),
- no temporary files left behind (the temporary folder is empty, no ``.partial`` or lock in ``--out``).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import shutil
import signal
import stat
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import fmpy
import numpy as np
import pytest
from hostile import FAULTS, compile_faulty, faulty_entries, pack_fmu, scenario_text
from json_schemas import check_file

from smcilc.cosim.cli import main
from smcilc.cosim.fmi.archive import MAX_ARCHIVE_ENTRIES
from smcilc.cosim.io import CERTIFICATE_FORMAT
from smcilc.cosim.result_set import ResultSet
from smcilc.cosim.scenario import bundled_scenarios

GANTRY = bundled_scenarios()["gantry_nominal_p"].read_text()
BINARY = f"binaries/{fmpy.platform}/faulty{fmpy.sharedLibraryExtension}"


@dataclasses.dataclass(frozen=True)
class Case:
    """One hostile input: ``build(folder, kit)`` writes it and returns the ``smcilc`` arguments (``--out`` added)."""

    name: str
    build: Callable
    code: int
    pattern: tuple[str, ...]


class Kit:
    """What the builders use: the faulty FMU's library, session-wide."""

    def __init__(self, library: Path, folder: Path) -> None:
        self.library, self.folder = library, folder

    def fmu(self, name: str = "plant.fmu", entries: dict | None = None, identifier: str = "faulty",
            description: str | None = None) -> Path:
        return pack_fmu(self.folder / name, entries if entries is not None else
                        faulty_entries(self.library, identifier, description))

    def scenario(self, fmu: Path, fault: str = "none", name: str = "s.toml", **kwargs) -> Path:
        path = self.folder / name
        path.write_text(scenario_text(fmu, fault, **kwargs))
        return path

    def fault(self, fault: str, **kwargs) -> list[str]:
        """A campaign whose FMU misbehaves; by default in doStep at sample 2 of campaign trial 1."""
        kwargs.setdefault("after", 17)  # 2 restart probes, 13 identification trials, the self-check, trial 0
        return ["run", str(self.scenario(self.fmu(), fault, **kwargs))]

    def instantiate_fault(self, code: int) -> list[str]:
        """An FMU compiled to misbehave in fmi2Instantiate."""
        library = compile_faulty(self.folder / f"build{code}", defines={"FAULT_AT_INSTANTIATE": code})
        return ["run", str(self.scenario(pack_fmu(self.folder / "plant.fmu", faulty_entries(library))))]

    def gantry(self, old: str, new: str | bytes, name: str = "s.toml") -> list[str]:
        assert old in GANTRY
        path = self.folder / name
        before, after = GANTRY.encode().split(old.encode(), 1)
        path.write_bytes(before + (new if isinstance(new, bytes) else new.encode()) + after)
        return ["run", str(path)]

    def reference_csv(self, content: bytes, column: str = "y_d", rows: int | None = None) -> list[str]:
        csv = self.folder / "ref.csv"
        csv.write_bytes(content)
        return self.gantry('kind = "paper_gantry"', f'kind = "csv"\ncsv = "{csv}"\ncolumn = "{column}"')

    def disturbance_csv(self, content: bytes) -> list[str]:
        csv = self.folder / "tau.csv"
        csv.write_bytes(content)
        return self.gantry('[disturbance]\nkind = "none"',
                           f'[disturbance]\nkind = "csv"\ncsv = "{csv}"\ncolumn = "tau"')

    def expression(self, text: str) -> list[str]:
        return self.gantry('kind = "paper_gantry"', f'kind = "expression"\nexpression = {json.dumps(text)}')

    def archive(self, mutate: Callable[[dict], dict] | None = None, raw: Callable[[bytes], bytes] | None = None,
                in_process: bool = False, **plant) -> list[str]:
        """A run of the faulty FMU's archive, changed; ``in_process`` for inputs refused before any native code
        is loaded (the worker's way of relaying a refusal is exercised by the other cases)."""
        entries = faulty_entries(self.library)
        if mutate is not None:
            entries = mutate(entries)
        fmu = self.fmu(entries=entries)
        if raw is not None:
            fmu.write_bytes(raw(fmu.read_bytes()))
        extra = "\n".join(f'{k} = "{v}"' for k, v in plant.items())
        return ["run", str(self.scenario(fmu, extra_plant=extra))] + (["--in-process"] if in_process else [])


def _central(data: bytes, field: int, fmt: str, value: int, local_field: int | None = None) -> bytes:
    """Patch a field of the first central-directory record (and of its local header) of a zip."""
    out = bytearray(data)
    cd = out.find(b"PK\x01\x02")
    struct.pack_into(fmt, out, cd + field, value)
    if local_field is not None:
        struct.pack_into(fmt, out, local_field, value)
    return bytes(out)


def _with(entries: dict, **changes) -> dict:
    return {**entries, **changes}


def _md(old: str, new: str) -> Callable[[dict], dict]:
    def mutate(entries: dict) -> dict:
        text = entries["modelDescription.xml"].decode()
        assert old in text
        return _with(entries, **{"modelDescription.xml": text.replace(old, new).encode()})
    return mutate


def _deflate_corrupted(data: bytes) -> bytes:
    info = zipfile.ZipFile(io.BytesIO(data)).getinfo(BINARY)
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    out = bytearray(data)
    for i in range(start + 5, start + 25):
        out[i] ^= 0xA5
    return bytes(out)


def _lying_size(data: bytes) -> bytes:
    """Declare modelDescription.xml 100 bytes shorter than it is (central directory and local header)."""
    info = zipfile.ZipFile(io.BytesIO(data)).getinfo("modelDescription.xml")
    out = bytearray(data)
    offset = 0
    while (offset := out.find(b"PK\x01\x02", offset)) >= 0:  # the central record of this entry
        name_length = struct.unpack_from("<H", out, offset + 28)[0]
        if out[offset + 46: offset + 46 + name_length] == b"modelDescription.xml":
            struct.pack_into("<I", out, offset + 24, info.file_size - 100)
            break
        offset += 4
    struct.pack_into("<I", out, info.header_offset + 22, info.file_size - 100)
    return bytes(out)


def _many_entries(entries: dict) -> dict:
    return {**entries, **{f"resources/{i}.txt": b"" for i in range(MAX_ARCHIVE_ENTRIES)}}


def _bomb(entries: dict) -> dict:
    return {**entries, "resources/zeros.bin": bytes(24 << 20)}


def _odd(*extra: tuple[str, int, bytes]) -> Callable[[dict], dict]:
    """Entries added with a Unix file type and mode (``ZipInfo`` keys: :func:`hostile.pack_fmu` keeps them)."""
    def mutate(entries: dict) -> dict:
        added = {}
        for name, mode, data in extra:
            info = zipfile.ZipInfo(name)
            info.create_system, info.external_attr = 3, mode << 16
            added[info] = data
        return {**entries, **added}
    return mutate


CASES = [
    # -- faulty FMUs compiled from C: the plant failed, exit 3 ------------------------------------------------
    Case("segfault", lambda k: k.fault("segfault"), 3, ("SIGSEGV", "trial 1, sample t=2 of 5")),
    Case("abort", lambda k: k.fault("abort"), 3, ("SIGABRT", "trial 1, sample t=2", "about to abort")),
    Case("exit0", lambda k: k.fault("exit0"), 3, ("exit status 0", "trial 1, sample t=2", "about to exit(0)")),
    Case("exit3", lambda k: k.fault("exit3"), 3, ("exit status 3", "trial 1, sample t=2")),
    Case("hang", lambda k: k.fault("hang", extra_plant="trial_timeout = 1"), 3,
         ("trial timeout of 1 s", "trial 1, sample t=2", "--trial-timeout", "about to hang")),
    Case("busy_loop", lambda k: k.fault("spin", extra_plant="trial_timeout = 1"), 3,
         ("trial timeout of 1 s", "trial 1, sample t=2")),
    Case("memory_leak", lambda k: k.fault("leak", extra_plant="memory_limit = 200", horizon=40), 3,
         ("past the limit of 200 MB", "trial 1", "--memory-limit")),
    Case("error_status", lambda k: k.fault("error"), 3,
         ("trial 1, sample t=2: doStep returned Error", "injected fault 7 at step 2")),
    Case("fatal_status", lambda k: k.fault("fatal"), 3, ("doStep returned Fatal",)),
    Case("discard_status", lambda k: k.fault("discard"), 3, ("doStep returned Discard",)),
    Case("nan_output", lambda k: k.fault("nan"), 3, ("trial 1, sample t=2: output y(t+1) is not finite (nan)",)),
    Case("inf_output", lambda k: k.fault("inf"), 3, ("output y(t+1) is not finite (inf)",)),
    Case("stack_overflow", lambda k: k.fault("stack_overflow"), 3, ("SIGSEGV", "trial 1")),
    Case("kills_itself", lambda k: k.fault("sigkill"), 3, ("SIGKILL", "trial 1, sample t=2")),
    Case("closes_all_files", lambda k: k.fault("close_fds"), 3, ("ended the worker process",)),
    Case("writes_garbage", lambda k: k.fault("garbage"), 3, ("not a message",)),
    Case("crash_in_identification", lambda k: k.fault("segfault", after=4), 3,
         ("SIGSEGV", "identification trial 3 of 13")),
    Case("error_in_initialisation", lambda k: k.fault("error", step=-1, after=0), 3, ("initialisation failed",)),
    Case("hang_in_initialisation", lambda k: k.fault("hang", step=-1, after=0, extra_plant="trial_timeout = 1"), 3,
         ("trial timeout of 1 s while opening the FMU",)),
    Case("crash_in_instantiate", lambda k: k.instantiate_fault(1), 3, ("SIGSEGV", "while opening the FMU")),
    Case("null_instance", lambda k: k.instantiate_fault(7), 3, ("instantiation failed", "refusing to instantiate")),
    # -- archives and model descriptions: bad input, exit 2 --------------------------------------------------
    Case("not_a_zip", lambda k: k.archive(raw=lambda b: b"this is text, not an FMU\n"), 2, ("not a readable FMU",)),
    Case("empty_file", lambda k: k.archive(raw=lambda b: b""), 2, ("not a readable FMU",)),
    Case("truncated_zip", lambda k: k.archive(raw=lambda b: b[: len(b) // 2]), 2, ("not a readable FMU",)),
    Case("no_model_description", lambda k: k.archive(lambda e: {BINARY: e[BINARY]}), 2,
         ("plant.fmu", "modelDescription.xml")),
    Case("broken_xml", lambda k: k.archive(lambda e: _with(e, **{"modelDescription.xml": b"<fmiModelDescription"})),
         2, ("cannot read modelDescription.xml",)),
    Case("zip_slip", lambda k: k.archive(lambda e: _with(e, **{"../evil.txt": b"x"})), 2,
         ("'../evil.txt'", "points outside the FMU")),
    Case("absolute_entry", lambda k: k.archive(lambda e: _with(e, **{"/tmp/evil.txt": b"x"})), 2,
         ("'/tmp/evil.txt' is an absolute path",)),
    Case("too_many_entries", lambda k: k.archive(_many_entries), 2, ("entries, more than the limit",)),
    Case("zip_bomb", lambda k: k.archive(_bomb), 2, ("resources/zeros.bin", "refused as a zip bomb")),
    Case("corrupt_deflate", lambda k: k.archive(raw=_deflate_corrupted), 2, ("corrupt archive: entry", BINARY)),
    Case("lying_size", lambda k: k.archive(raw=_lying_size), 2, ("'modelDescription.xml'",)),
    Case("encrypted_entry", lambda k: k.archive(raw=lambda b: _central(b, 8, "<H", 1, 6)), 2, ("is encrypted",)),
    Case("identifier_outside", lambda k: k.archive(_md('modelIdentifier="faulty"', 'modelIdentifier="../lib"')), 2,
         ("modelIdentifier '../lib' is not a plain file name",)),
    Case("identifier_with_path", lambda k: k.archive(_md('modelIdentifier="faulty"', 'modelIdentifier="x/faulty"')),
         2, ("modelIdentifier 'x/faulty' is not a plain file name",)),
    Case("no_binary", lambda k: k.archive(lambda e: {"modelDescription.xml": e["modelDescription.xml"]}), 2,
         ("no binary for this platform", BINARY)),
    Case("binary_not_a_library", lambda k: k.archive(lambda e: _with(e, **{BINARY: b"\x7fELF not really"})), 2,
         ("cannot load the binary",)),
    Case("only_model_exchange", lambda k: k.archive(_md("<CoSimulation", "<ModelExchange")), 2,
         ("plant.fmu",)),
    Case("symlink_folder_then_a_file_under_it", lambda k: k.archive(_odd(("resources", stat.S_IFLNK | 0o777, b"/tmp"),
                                                                         ("resources/evil.txt", stat.S_IFREG | 0o644,
                                                                          b"x"))),
         2, ("archive entry 'resources' is a symbolic link, not a file or folder",)),
    Case("fifo_entry", lambda k: k.archive(_odd(("resources/pipe", stat.S_IFIFO | 0o644, b"")), in_process=True),
         2,
         ("'resources/pipe' is a FIFO",)),
    Case("device_entry", lambda k: k.archive(_odd(("resources/tty", stat.S_IFCHR | 0o644, b"")), in_process=True),
         2,
         ("'resources/tty' is a character device",)),
    Case("folder_with_data", lambda k: k.archive(_odd(("resources/", stat.S_IFDIR | 0o755, b"hidden")),
                                                 in_process=True), 2,
         ("'resources/' is a folder, but holds 6 bytes",)),
    Case("entry_under_a_file", lambda k: k.archive(lambda e: _with(e, resources=b"a file", **{"resources/x.txt": b""}),
                                                   in_process=True),
         2, ("'resources/x.txt' lies under entry 'resources', which is a file",)),
    Case("dot_in_entry_path", lambda k: k.archive(lambda e: _with(e, **{"resources/./x.txt": b""}), in_process=True),
         2, ("'resources/./x.txt' has an empty or '.' component",)),
    Case("output_aliases_the_input",
         lambda k: k.archive(_md('name="y" valueReference="2"', 'name="y" valueReference="0"')), 2,
         ("key 'plant.output': 'y' is an alias of the control input 'u' ('plant.input': value reference 0)",)),
    Case("disturbance_aliases_the_input",
         lambda k: k.archive(_md('name="tau" valueReference="1"', 'name="tau" valueReference="0"'), in_process=True),
         2, ("key 'plant.disturbance': 'tau' is an alias of the control input 'u'", "distinct variables")),
    Case("step_size_nan", lambda k: k.archive(_md('stepSize="1"', 'stepSize="nan"'), in_process=True), 2,
         ("key 'plant.step_size': the FMU's DefaultExperiment stepSize is nan, not a positive number",)),
    Case("step_size_negative", lambda k: k.archive(_md('stepSize="1"', 'stepSize="-0.5"'), in_process=True), 2,
         ("DefaultExperiment stepSize is -0.5, not a positive number",)),
    Case("fmi2_description_declaring_3",
         lambda k: k.archive(_md('fmiVersion="2.0"', 'fmiVersion="3.0"'), in_process=True), 2,
         ('plant.fmu: cannot read modelDescription.xml (fmiVersion="3.0", but its variables are FMI 2.0 '
          "<ScalarVariable> elements)",)),
    Case("missing_variable", lambda k: k.archive(output="speed"), 2, ("no variable 'speed'", "plant.output")),
    Case("variable_not_an_input", lambda k: k.archive(input="y"), 2, ("'y'", "plant.input")),
    # -- scenarios and their files: bad input, exit 2 --------------------------------------------------------
    Case("not_toml", lambda k: k.gantry("trials = 500", "trials = = 500"), 2, ("not valid TOML",)),
    Case("not_utf8", lambda k: k.gantry('name = "gantry_nominal_p"', b'name = "caf\xe9"'), 2,
         ("s.toml: scenario is not UTF-8 text (byte 0xe9",)),
    Case("unknown_key", lambda k: k.gantry("seed = 1", "seed = 1\ncolour = 3"), 2, ("'colour'", "allowed")),
    Case("negative_timeout", lambda k: k.gantry('[plant]', '[plant]\ntrial_timeout = -1'), 2, ("plant.trial_timeout",)),
    Case("tiny_memory_limit", lambda k: k.gantry('[plant]', '[plant]\nmemory_limit = 10'), 2,
         ("plant.memory_limit",)),
    Case("no_arguments_call", lambda k: k.expression("sin()"), 2, ("sin() takes 1 argument(s), found 0",)),
    Case("out_positional", lambda k: k.expression("sin(t, t)"), 2, ("sin() takes 1 argument(s), found 2",)),
    Case("out_keyword", lambda k: k.expression("sin(t, out=t)"), 2, ("keyword arguments are not allowed",)),
    Case("import_in_expression", lambda k: k.expression("__import__('os').system('touch pwned')"), 2,
         ("reference.expression", "is not allowed")),
    Case("non_finite_expression", lambda k: k.expression("1 / (t - t)"), 2, ("not finite at sample 1 of 11",)),
    Case("overflowing_expression", lambda k: k.expression("10 ** 400 + t"), 2, ("not finite",)),
    Case("csv_not_a_number", lambda k: k.reference_csv(b"y_d\n" + b"0.1\n" * 5 + b"hunter2\n" + b"0.1\n" * 5), 2,
         ("ref.csv, line 7, column 1 ('y_d'): not a number",)),
    Case("csv_of_a_secret", lambda k: k.reference_csv(b"root:SECRET-TOKEN:0:0\n1\n"), 2,
         ("ref.csv: no column 'y_d'", "do not look like column names")),
    Case("csv_not_utf8", lambda k: k.reference_csv(b"y_d\n\xff\xfe\n"), 2, ("ref.csv: CSV file is not UTF-8",)),
    Case("csv_wrong_rows", lambda k: k.reference_csv(b"y_d\n0.1\n0.2\n"), 2,
         ("ref.csv: column 'y_d' has 2 rows, expected 11",)),
    Case("nan_in_disturbance", lambda k: k.disturbance_csv(b"tau\n" + b"0\n" * 4 + b"nan\n" + b"0\n" * 6), 2,
         ("tau.csv, line 6, column 1 ('tau'): value is not finite (nan)",)),
    Case("huge_horizon", lambda k: k.gantry("horizon = 11", "horizon = 100000000000"), 2,
         ("horizon 100000000000", "needs an estimated", "available")),
    Case("zero_trials", lambda k: ["run", str(bundled_scenarios()["gantry_nominal_p"]), "--trials", "0"], 2,
         ("--trials: expected an integer >= 1, found 0",)),
    Case("tiny_memory_option", lambda k: ["run", str(bundled_scenarios()["gantry_nominal_p"]), "--memory-limit", "1"],
         2, ("--memory-limit: expected at least 64 MB",)),
    Case("verify_huge_gamma", lambda k: ["verify", k.gantry('gamma = "proposed"', 'gamma = 1e300')[1]], 2,
         ("'law.gamma': 1e+300 is beyond",)),
]
# runs that must succeed although the FMU is noisy: a faulty FMU never makes smcilc exit 0, a noisy one does
BENIGN = [
    Case("chatty_fmu", lambda k: k.fault("chatty"), 0, ()),
    Case("warning_status", lambda k: k.fault("warning"), 0, ()),
    Case("name_outside_results", lambda k: k.gantry('name = "gantry_nominal_p"', 'name = "../../escaped"'), 0, ()),
]


def test_the_corpus_is_large_and_covers_every_fault():
    assert len(CASES) >= 40
    exercised = {case.name for case in CASES + BENIGN}
    for fault in ("segfault", "abort", "exit0", "exit3", "hang", "error", "nan"):
        assert fault in exercised or any(fault in name for name in exercised), fault
    assert {"leak", "spin", "stack_overflow", "sigkill", "close_fds", "garbage", "chatty", "warning", "fatal",
            "discard", "inf"} <= set(FAULTS)


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """A working folder, a private temporary folder, and a folder for the inputs."""
    work, tmp, inputs = tmp_path / "work", tmp_path / "tmp", tmp_path / "inputs"
    for folder in (work, tmp, inputs):
        folder.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.setenv("TMPDIR", str(tmp))
    return work, tmp, inputs


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*")}


@pytest.mark.parametrize("case", CASES + BENIGN, ids=lambda c: c.name)
def test_hostile_input(case, sandbox, faulty_library, capsys):
    work, tmp, inputs = sandbox
    argv = case.build(Kit(faulty_library, inputs))
    out = work / "out" if case.name != "name_outside_results" else None
    before = _snapshot(inputs)
    code = main([*argv, "--quiet"] + (["--out", str(out)] if out is not None else []))
    err = capsys.readouterr().err
    assert code == case.code, err
    if case.code:
        assert err.startswith("smcilc") and err.count("\n") == 1, err
        assert "Traceback" not in err
        for words in case.pattern:
            assert words in err, (words, err)
    assert "SECRET" not in err and "hunter2" not in err
    assert not (work / "pwned").exists() and not (inputs / "pwned").exists()
    # nothing outside --out: the working folder holds --out only (or results/<sanitised name>)
    assert sorted(p.name for p in work.iterdir()) in ([], ["out"], ["results"])
    if case.name == "name_outside_results":
        assert (work / "results" / "escaped" / "manifest.json").exists()
    assert _snapshot(inputs) == before
    assert list(tmp.iterdir()) == [], "temporary files left behind"
    if out is not None and out.exists():
        assert not [p.name for p in out.iterdir() if p.name.startswith(".")]
        if case.code == 3 and (out / "manifest.json").exists():
            manifest = json.loads((out / "manifest.json").read_text())
            assert manifest["status"] == "failed" and manifest["failed_at"]["cause"]
            check_file(out / "manifest.json", "manifest")
        if case.code == 2:
            assert not any(p.is_file() for p in out.rglob("*"))  # bad input writes no results


def test_no_faulty_fmu_makes_smcilc_exit_0():
    faults = [c for c in CASES if c.code == 3]
    assert len(faults) >= 15 and all(c.code != 0 for c in faults)


def test_a_second_run_into_the_same_out_is_refused(sandbox, capsys):
    work, _, _ = sandbox
    with ResultSet(work / "out"):
        assert main(["run", str(bundled_scenarios()["gantry_nominal_p"]), "--out", str(work / "out"), "--quiet"]) == 2
    assert "in use by another smcilc command" in capsys.readouterr().err


def test_the_fmu_cache_trusts_only_the_file_beside_its_record(tmp_path, specs):
    from smcilc.fmus.build import build_fmu, read_built

    record = build_fmu(specs["gantry_x"], 2, tmp_path)
    path = Path(record.path)
    sidecar = path.with_suffix(".json")
    assert read_built(path) == record
    data = json.loads(sidecar.read_text())
    elsewhere = tmp_path / "elsewhere.fmu"
    elsewhere.write_bytes(path.read_bytes())
    sidecar.write_text(json.dumps({**data, "path": str(elsewhere)}))
    assert read_built(path) is None  # the sidecar points elsewhere: rebuild
    sidecar.write_text(json.dumps(data))
    with open(path, "ab") as fh:
        fh.write(b"\0")
    assert read_built(path) is None  # the FMU changed under its record: rebuild
    assert build_fmu(specs["gantry_x"], 2, tmp_path).sha256 == record.sha256
    os.remove(elsewhere)


# -- the user's files: what a command finds in its folder is never lost ----------------------------------------
GANTRY_FILE = str(bundled_scenarios()["gantry_nominal_p"])
RUN = ["run", GANTRY_FILE, "--trials", "2", "--in-process"]  # the result set is the point, not the isolation
SET = ("manifest.json", "metrics.csv", "signals.npz")


@dataclasses.dataclass(frozen=True)
class FolderCase:
    """A folder as a command finds it: ``build(out, kit)`` fills it and returns the whole command line.

    ``replaced``: the files of ``out`` the command may replace or remove (a previous smcilc set's); every other
    file of the working folder must be there afterwards, byte for byte.
    """

    name: str
    build: Callable
    code: int
    pattern: tuple[str, ...]
    replaced: tuple[str, ...] = ()
    after: Callable | None = None


class FolderKit:
    """What the folder builders use: a finished run's set and a failed run's checkpoint (session-wide)."""

    def __init__(self, previous: Path, failed: Path, faulty: Path, inputs: Path) -> None:
        self.previous, self.failed, self.faulty, self.inputs = previous, failed, faulty, inputs

    def copy(self, source: Path, out: Path) -> Path:
        shutil.copytree(source, out)
        return out

    def gantry(self, out: Path, old: str, new: str) -> list[str]:
        path = self.inputs / "s.toml"
        path.write_text(GANTRY.replace(old, new).replace('gamma = "proposed"', "gamma = 1000.0"))
        return ["run", str(path), "--trials", "2", "--in-process", "--out", str(out)]

    def verification(self, out: Path, manifest: bool = True) -> None:
        out.mkdir()
        (out / "certificate.json").write_text(f'{{"format_version": {CERTIFICATE_FORMAT}, "passed": true}}\n')
        (out / "arrays.npz").write_bytes(b"PK\x05\x06" + bytes(18))
        (out / "report.html").write_text("<html>verified</html>\n")
        if manifest:
            files = {n: {"bytes": (out / n).stat().st_size, "sha256": _sha256(out / n)}
                     for n in ("certificate.json", "arrays.npz", "report.html")}
            (out / "manifest.json").write_text(json.dumps({"command": "verify", "status": "completed",
                                                           "files": files}))

    def resume(self, out: Path, edit: Callable[[Path], None]) -> list[str]:
        self.copy(self.failed, out)
        edit(out / "checkpoint")
        return ["run", str(self.faulty), "--out", str(out), "--resume"]

    def recheck(self, out: Path, certificate: str, arrays: bytes | None = None) -> list[str]:
        out.mkdir()
        (out / "certificate.json").write_text(certificate)
        if arrays is not None:
            (out / "arrays.npz").write_bytes(arrays)
        return ["verify", "--recheck", str(out / "certificate.json")]


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _state(edit: Callable[[dict], None]) -> Callable[[Path], None]:
    def change(folder: Path) -> None:
        doc = json.loads((folder / "state.json").read_text())
        edit(doc)
        (folder / "state.json").write_text(json.dumps(doc))
    return change


def _truncate(name: str) -> Callable[[Path], None]:
    def change(folder: Path) -> None:
        path = next(folder.glob(name))
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return change


def _users(out: Path, files: dict[str, str]) -> Path:
    """The user's own files in ``out`` (name -> text; names may hold folders)."""
    for name, text in files.items():
        path = out / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return out


def _run(out: Path, *extra: str) -> list[str]:
    return [*RUN, "--out", str(out), *extra]


def _forged(out: Path, k: FolderKit) -> list[str]:
    _users(out, {"notes.txt": "mine", "sub/inner.txt": "mine too"})
    (out.parent / "outside.txt").write_text("beside --out")
    record = {"bytes": 4, "sha256": "0" * 64}
    names = ("notes.txt", "sub/inner.txt", "../outside.txt", "/etc/hostname", "signals.npz", ".", "")
    (out / "manifest.json").write_text(json.dumps({"files": dict.fromkeys(names, record)}))
    return [*RUN, "--out", str(out)]


def _another_campaigns_key(out: Path, k: FolderKit) -> list[str]:
    from smcilc.cosim.checkpoint import scenario_key
    from smcilc.cosim.scenario import load_scenario

    other = k.inputs / "longer.toml"
    other.write_text(Path(k.faulty).read_text().replace("horizon = 5", "horizon = 6"))
    key = scenario_key(load_scenario(other), True)
    args = k.resume(out, _state(lambda doc: doc.update(scenario_key=key)))
    return [*args[:1], str(other), *args[2:]]


def _verification_gone(out: Path) -> None:
    assert not any((out / n).exists() for n in ("certificate.json", "arrays.npz", "report.html"))  # as a whole


def _reference_from_the_set(out: Path, k: FolderKit) -> list[str]:
    """The reference is a file of the set the run replaces (its learned input, exported as CSV): read first."""
    k.copy(k.previous, out)
    assert main(["export", str(out), "--format", "csv"]) == 0
    csv = out / "feedforward.csv"
    return k.gantry(out, 'kind = "paper_gantry"', f'kind = "csv"\ncsv = "{csv}"\ncolumn = "u"')


def _users_reference(out: Path, k: FolderKit) -> list[str]:
    _users(out, {"metrics.csv": "y_d\n" + "0.01\n" * 11})
    return k.gantry(out, 'kind = "paper_gantry"', f'kind = "csv"\ncsv = "{out / "metrics.csv"}"\ncolumn = "y_d"')


def _symlinked_result_name(out: Path, k: FolderKit) -> list[str]:
    (k.inputs / "precious.csv").write_text("the user's\n")
    out.mkdir()
    (out / "metrics.csv").symlink_to(k.inputs / "precious.csv")
    return [*RUN, "--out", str(out)]


def _truncated_set(out: Path, k: FolderKit) -> list[str]:
    """A set whose signals.npz was cut short and its manifest made to match: read, it is bad input."""
    k.copy(k.previous, out)
    signals = out / "signals.npz"
    signals.write_bytes(signals.read_bytes()[:400])
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["files"]["signals.npz"] = {"bytes": 400, "sha256": _sha256(signals)}
    (out / "manifest.json").write_text(json.dumps(manifest))
    return ["export", str(out), "--format", "csv"]


CERTIFICATE = {"format_version": CERTIFICATE_FORMAT, "inputs": {"arrays": {}}, "checks": [], "answers": {},
               "required": ["converges"], "margins": {}, "cosim": {}, "law": {}}

FOLDER_CASES = [
    # -- the result set deletes only its own files ----------------------------------------------------------
    FolderCase("users_checkpoint_and_metrics",
               lambda out, k: _run(_users(out, {"checkpoint/model.pt": "weights", "metrics.csv": "mine\n"})), 2,
               ("out/checkpoint: holds 'model.pt', which smcilc did not write", "--force")),
    FolderCase("users_metrics_at_a_result_name",
               lambda out, k: _run(_users(out, {"metrics.csv": "mine\n"})), 2,
               ("out/metrics.csv: exists and is not a file of an smcilc result set", "or pass --force")),
    FolderCase("force_overwrites_the_names_of_the_set_only",
               lambda out, k: _run(_users(out, {"checkpoint/model.pt": "w", "notes.txt": "n", "metrics.csv": "mine\n"}),
                                   "--force"), 0, (), replaced=("metrics.csv",)),
    FolderCase("symlink_at_a_result_name", _symlinked_result_name, 2, ("out/metrics.csv: exists and is not a file",)),
    FolderCase("forged_manifest", _forged, 0, (), replaced=("manifest.json",)),
    FolderCase("forged_manifest_on_the_users_metrics",
               lambda out, k: _run(_users(out, {"metrics.csv": "mine\n", "manifest.json": json.dumps(
                   {"files": {"metrics.csv": {"bytes": 5, "sha256": "0" * 64}}})})), 2,
               ("out/metrics.csv: exists and is not a file of an smcilc result set",)),
    FolderCase("reference_csv_of_the_previous_set", _reference_from_the_set, 0, (), replaced=(*SET, "feedforward.csv"),
               after=lambda out: not (out / "feedforward.csv").exists() or pytest.fail("the old export stayed")),
    FolderCase("users_reference_csv_at_a_result_name", _users_reference, 2, ("out/metrics.csv: exists and is not",)),
    FolderCase("a_checkpoint_file", lambda out, k: _run(_users(out, {"checkpoint": "notes"})), 2,
               ("out/checkpoint: holds a file (not a checkpoint folder)",)),
    FolderCase("dangling_symlink_as_out",
               lambda out, k: (out.symlink_to(out.parent / "nowhere"), [*RUN, "--out", str(out)])[1], 2,
               ("out: the output folder is a symbolic link to", "which does not exist")),
    # -- one command's set per folder -----------------------------------------------------------------------
    FolderCase("run_into_a_verification", lambda out, k: (k.verification(out), [*RUN, "--out", str(out)])[1], 2,
               ("holds the result set of `smcilc verify` (manifest.json)", "`smcilc run` does not mix",
                "--force to replace that set as a whole")),
    FolderCase("run_replaces_a_verification_as_a_whole",
               lambda out, k: (k.verification(out), [*RUN, "--out", str(out), "--force"])[1], 0, (),
               replaced=("certificate.json", "arrays.npz", "report.html", "manifest.json"),
               after=_verification_gone),
    FolderCase("run_into_an_old_verification",
               lambda out, k: (k.verification(out, manifest=False), [*RUN, "--out", str(out), "--force"])[1], 2,
               ("holds the result set of `smcilc verify` (certificate.json)", "remove that set first")),
    FolderCase("verify_into_a_run", lambda out, k: (k.copy(k.previous, out),
                                                    ["verify", GANTRY_FILE, "--out", str(out)])[1], 2,
               ("holds the result set of `smcilc run` (manifest.json)", "`smcilc verify` does not mix")),
    FolderCase("run_into_a_sweep", lambda out, k: _run(_users(out, {"sweep.json": "{}"})), 2,
               ("holds the result set of `smcilc sweep` (sweep.json)",)),
    FolderCase("run_into_a_regression",
               lambda out, k: _run(_users(out, {"regress.json": "{}"})), 2,
               ("holds the result set of `smcilc regress` (regress.json)",)),
    FolderCase("export_of_a_truncated_set", _truncated_set, 2, ("out/signals.npz: cannot read u and t (BadZipFile)",)),
    # -- checkpoints: anything unreadable or unfitting is bad input, and stays where it is -----------------
    FolderCase("truncated_checkpoint_arrays", lambda out, k: k.resume(out, _truncate("state-*.npz")), 2,
               ("out/checkpoint: checkpoint unreadable (BadZipFile",)),
    FolderCase("truncated_identification", lambda out, k: k.resume(out, _truncate("identification.npz")), 2,
               ("out/checkpoint: checkpoint unreadable",)),
    FolderCase("truncated_signal_journal", lambda out, k: k.resume(out, _truncate("u.f64")), 2,
               ("out/checkpoint/u.f64: holds", "truncated?")),
    FolderCase("checkpoint_not_an_object",
               lambda out, k: k.resume(out, lambda f: (f / "state.json").write_text("[1, 2]")), 2,
               ("state.json: not a checkpoint (a JSON list",)),
    FolderCase("checkpoint_of_another_campaign_key_edited", _another_campaigns_key, 2,
               ("array 'u' is float64 of shape (5,), this campaign needs numbers of shape (6,)",)),
    FolderCase("checkpoint_arrays_outside", lambda out, k: k.resume(out, _state(
        lambda doc: doc.update(arrays="../../elsewhere.npz"))), 2, ("state.json: key 'arrays': expected a file name",)),
    FolderCase("checkpoint_past_the_last_trial", lambda out, k: k.resume(out, _state(lambda doc: doc.update(k=99))), 2,
               ("state.json: key 'k': expected an integer 0..6",)),
    FolderCase("foreign_file_in_the_checkpoint",
               lambda out, k: k.resume(out, lambda f: (f / "model.pt").write_text("w")), 2,
               ("out/checkpoint: holds 'model.pt', which smcilc did not write",)),
    # -- verify --recheck: only the certificate's own folder, any unreadable file is bad input -------------
    FolderCase("certificate_a_json_list", lambda out, k: k.recheck(out, "[1, 2]"), 2,
               ("certificate.json: cannot read the certificate: a JSON list, not a certificate object",)),
    FolderCase("certificate_null", lambda out, k: k.recheck(out, "null"), 2,
               ("a JSON NoneType, not a certificate object",)),
    FolderCase("arrays_outside_the_certificates_folder", lambda out, k: k.recheck(out, json.dumps(
        {**CERTIFICATE, "inputs": {"arrays": {}, "arrays_file": "../../../etc/passwd"}})), 2,
               ("'inputs.arrays_file' '../../../etc/passwd' is not a plain file name",)),
    FolderCase("truncated_arrays", lambda out, k: k.recheck(out, json.dumps(CERTIFICATE), b"PK\x03\x04trunc"), 2,
               ("out/arrays.npz: cannot read the certificate's arrays",)),
]


@pytest.fixture(scope="session")
def user_file_kit(tmp_path_factory, faulty_fmu):
    """A finished run's set (11 trials) and a failed run's checkpoint, made once."""
    folder = tmp_path_factory.mktemp("user-files")
    previous = folder / "previous"
    assert main([*RUN[:2], "--trials", "11", "--in-process", "--out", str(previous), "--quiet"]) == 0
    faulty = folder / "faulty.toml"
    faulty.write_text(scenario_text(faulty_fmu, "error", after=18, trials=6))
    failed = folder / "failed"
    assert main(["run", str(faulty), "--out", str(failed), "--quiet"]) == 3
    assert (failed / "checkpoint" / "state.json").exists()
    return previous, failed, faulty


def _contents(folder: Path) -> dict[str, bytes | str]:
    out = {}
    for p in folder.rglob("*"):
        if p.is_symlink():
            out[str(p.relative_to(folder))] = f"link -> {os.readlink(p)}"
        elif p.is_file():
            out[str(p.relative_to(folder))] = p.read_bytes()
    return out


@pytest.mark.parametrize("case", FOLDER_CASES, ids=lambda c: c.name)
def test_the_users_files_are_kept(case, sandbox, user_file_kit, capsys):
    work, tmp, inputs = sandbox
    out = work / "out"
    argv = case.build(out, FolderKit(*user_file_kit, inputs))
    before = {**_contents(work), **{f"inputs/{k}": v for k, v in _contents(inputs).items()}}
    quiet = argv[0] == "run" or (argv[0] == "verify" and "--recheck" not in argv)
    code = main([*argv, "--quiet"] if quiet else argv)
    err = capsys.readouterr().err
    assert code == case.code, err
    if case.code:
        assert err.startswith("smcilc") and err.count("\n") == 1 and "Traceback" not in err, err
        for words in case.pattern:
            assert words in err, (words, err)
    after = {**_contents(work), **{f"inputs/{k}": v for k, v in _contents(inputs).items()}}
    kept = {name: data for name, data in before.items() if name not in {f"out/{r}" for r in case.replaced}}
    assert {name: after.get(name) for name in kept} == kept, "a file the user had changed or went"
    if case.code == 0 and argv[0] == "run":
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["status"] == "completed" and set(manifest["files"]) == {"metrics.csv", "signals.npz"}
    assert list(tmp.iterdir()) == [], "temporary files left behind"
    if out.is_dir():
        assert not [p.name for p in out.rglob(".*")], "temporary files left in --out"
    if case.after is not None:
        case.after(out)


def test_the_lock_is_on_the_folder_itself(sandbox, capsys):
    """No lock file that removing could defeat: the folder is locked on an open descriptor."""
    work, _, _ = sandbox
    out = work / "out"
    with ResultSet(out):
        assert list(out.iterdir()) == []  # nothing to delete that would let a second run in
        assert main([*RUN, "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"{out}: the output folder is in use by another smcilc command (pid {os.getpid()})" in err
    assert main([*RUN, "--out", str(out), "--quiet"]) == 0  # released with the descriptor


# -- the process boundary: signals, a full disk, a read-only cache, the trial timeout ------------------------
def _smcilc(*args: str, env: dict | None = None, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "smcilc", *args], env={**os.environ, **(env or {})}, **kwargs)


def test_sigterm_and_sighup_stop_like_ctrl_c(tmp_path, faulty_fmu):
    """Each kills the worker, leaves the checkpoint, prints one line and exits 128 + its number; no temporary
    folder stays behind.  Both campaigns run side by side (the FMU sleeps 2 ms a trial, the ctypes loop)."""
    from smcilc.cosim.checkpoint import Checkpoint
    from smcilc.cosim.scenario import load_scenario

    scenario = tmp_path / "long.toml"
    scenario.write_text(scenario_text(faulty_fmu, "slow", step=1, after=0, trials=400, seconds=0.002))
    runs = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):
        out, private = tmp_path / sig.name, tmp_path / f"tmp-{sig.name}"
        private.mkdir()
        env = {"TMPDIR": str(private), "PYTHONUNBUFFERED": "1", "SMCILC_TRIAL_LOOP": "ctypes"}
        runs[sig] = (_smcilc("run", str(scenario), "--out", str(out), "--quiet", "--checkpoint-every", "0.05",
                             env=env, stderr=subprocess.PIPE, text=True), out, private)
    for sig, (proc, out, _) in runs.items():
        deadline = time.monotonic() + 60
        while not (out / "checkpoint" / "state.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1]
            time.sleep(0.01)
        proc.send_signal(sig)
    for sig, (proc, out, private) in runs.items():
        err = proc.communicate(timeout=30)[1]
        assert proc.returncode == 128 + sig == {signal.SIGTERM: 143, signal.SIGHUP: 129}[sig], err
        assert err == f"smcilc: interrupted by {sig.name}: a checkpoint in {out}; continue with --resume\n"
        assert list(private.iterdir()) == [], "the worker's temporary folder stayed"
        assert (out / "checkpoint" / "state.json").exists() and not (out / "manifest.json").exists()
        state, _ = Checkpoint(out / "checkpoint").load(load_scenario(scenario), True, 400, 5)  # resumable
        assert 0 <= state.k < 400


def test_an_ignored_hangup_stays_ignored_and_a_commit_holds_the_signals_back():
    from smcilc.cosim.stop_signals import deferred, stop_on_signals

    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as nohup starts a command
    terminate = signal.getsignal(signal.SIGTERM)
    try:
        reached = False
        with stop_on_signals() as stop:
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, signal.SIG_IGN)
            with pytest.raises(KeyboardInterrupt):
                with deferred():
                    os.kill(os.getpid(), signal.SIGTERM)
                    time.sleep(0.05)
                    reached = True  # not interrupted within the commit
                time.sleep(0.05)
            assert (reached, stop.received, stop.exit_status) == (True, signal.SIGTERM, 143)
        assert signal.getsignal(signal.SIGTERM) is terminate  # restored
    finally:
        signal.signal(signal.SIGHUP, previous)


def _namespace(*flags: str) -> list[str]:
    """``unshare`` in a user namespace (to mount a small file system, or to be an unprivileged user)."""
    command = ["unshare", "--user", *flags]
    try:
        ok = subprocess.run([*command, "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    if not ok:
        pytest.skip("needs user namespaces (unshare --user) for a real small disk or an unprivileged user")
    return command


ENOSPC_DRIVER = r"""
import contextlib, hashlib, io, json, os, sys
from pathlib import Path
from smcilc.cosim.cli import main

disk = Path(sys.argv[1])
out, report = disk / "out", {}

def run(name, *args):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        report[name] = main(["run", "gantry_nominal_p", "--out", str(out), "--quiet", "--in-process", *args])
    report[name + ".err"] = err.getvalue()

def digest():
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.iterdir()) if p.is_file()}

run("foreseen", "--trials", "3000")
report["foreseen.wrote"] = sorted(os.listdir(disk))
run("first", "--trials", "3")
before, i = digest(), 0
while True:  # use up the file system's inodes
    try:
        (disk / f"fill{i}").touch()
    except OSError:
        break
    i += 1
for k in range(1, 13):  # 12 files may still be made: the checkpoint's, not then the new set's
    (disk / f"fill{i - k}").unlink()
run("full", "--trials", "3")
report["intact"] = digest() == before
report["left"] = [str(p) for p in out.rglob(".*")]
print(json.dumps(report))
"""


def test_a_full_disk_is_foreseen_or_named_and_the_previous_set_stays(tmp_path):
    """On a real 1 MiB file system (tmpfs in a user namespace): a campaign too large for it is refused before it
    starts; a disk that runs out of room while a run writes (here: of inodes) gives one line naming the file,
    and the previous set stays intact byte for byte, with no temporary file.  (Every write of the checkpoint
    and the set goes through the same two handlers: ``Checkpoint._write_error`` and ``ResultSet._stage``.)"""
    command = _namespace("--map-root-user", "--mount")
    disk = tmp_path / "disk"
    disk.mkdir()
    script = f'mount -t tmpfs -o size=1m,nr_inodes=200 tmpfs "$1" && exec "{sys.executable}" -c "$2" "$1"'
    done = subprocess.run([*command, "sh", "-c", script, "sh", str(disk), ENOSPC_DRIVER], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.splitlines()[-1])
    foreseen = report["foreseen.err"]
    assert report["foreseen"] == 2 and foreseen.count("\n") == 1 and "need up to" in foreseen, report
    assert "but only 1.0 MiB is free" in foreseen and report["foreseen.wrote"] == []  # nothing written
    assert report["first"] == 0 and report["first.err"] == ""
    err = report["full.err"]
    assert report["full"] == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{disk}/out/" in err and "No space left on device" in err and "the previous result set is intact" in err
    assert "checkpoint" in err and report["intact"] and report["left"] == [], report


def test_a_read_only_cache_is_used_as_it_is():
    """A complete cache, copied elsewhere and made read-only, is used without writing (as an unprivileged user);
    an FMU missing from it is one line naming the folder that must be writable."""
    from smcilc.fmus.build import ensure_bundled_fmu

    prefix = [] if os.geteuid() else _namespace()  # root writes anywhere: be nobody
    top = Path(tempfile.mkdtemp(prefix="smcilc-ro-", dir="/tmp"))  # reachable by that user
    try:
        cache, out = top / "cache", top / "out"
        cache.mkdir()
        out.mkdir()
        built = Path(ensure_bundled_fmu("gantry_x", 2).path)  # in the session's cache
        for source in (built, built.with_suffix(".json")):
            shutil.copy2(source, cache / source.name)
        for path in (*cache.iterdir(), cache):
            path.chmod(0o555 if path.is_dir() else 0o444)
        for folder in (top, out):
            folder.chmod(0o777)
        env = {**os.environ, "SMCILC_FMU_DIR": str(cache)}
        driver = ("import sys; from smcilc.cosim.cli import main\n"
                  "for name in ('gantry_nominal_p', 'injection_nominal_p'):\n"
                  "    code = main(['run', name, '--trials', '2', '--quiet', '--in-process', '--out',\n"
                  "                 sys.argv[1] + '/' + name])\n"
                  "    print('=>', name, code, file=sys.stderr)\n")
        done = subprocess.run([*prefix, sys.executable, "-c", driver, str(out)], capture_output=True, text=True,
                              env=env, timeout=120)
        assert "=> gantry_nominal_p 0\n" in done.stderr and (out / "gantry_nominal_p" / "manifest.json").exists(), \
            done.stderr
        err, _, last = done.stderr.split("=> gantry_nominal_p 0\n", 1)[1].partition("=> ")
        assert last == "injection_nominal_p 2\n" and err.count("\n") == 1, done.stderr
        assert f"{cache}: the FMU cache is not writable" in err and "injection_molding" in err
        assert "SMCILC_FMU_DIR" in err and sorted(p.name for p in cache.iterdir()) == [built.name,
                                                                                   built.with_suffix(".json").name]
    finally:
        for path in (top, *top.rglob("*")):
            if path.is_dir():
                path.chmod(0o755)
        shutil.rmtree(top)


def test_each_trial_of_the_restart_check_has_the_whole_trial_timeout(tmp_path, faulty_fmu, monkeypatch):
    """The first trial of a job runs the restart check's two probe trials first: three trials of 0.2 s each
    within a trial timeout of 0.5 s pass, each timed on its own (they used to share one deadline)."""
    from worker_jobs import trials_into_region

    from smcilc.cosim.fmi.worker import WorkerPlant
    from smcilc.cosim.scenario import load_scenario

    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    path = tmp_path / "slow.toml"
    path.write_text(scenario_text(faulty_fmu, "slow", step=1, after=0, seconds=0.2, extra_plant="trial_timeout = 0.5"))
    inputs = np.ones((1, 3))
    start = time.monotonic()
    with WorkerPlant(load_scenario(path)) as plant:
        value = plant.run_job(trials_into_region, {"inputs": inputs}, samples=3, region_bytes=inputs.nbytes,
                              setup=lambda region: None, on_update=lambda update: None)
    assert value["trials"] == 1 and time.monotonic() - start > 0.6  # longer than one trial timeout in all
