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
import struct
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

import fmpy
import pytest
from hostile import FAULTS, compile_faulty, faulty_entries, pack_fmu, scenario_text

from smcilc.cosim.cli import main
from smcilc.cosim.fmi.archive import MAX_ARCHIVE_ENTRIES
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
                **plant) -> list[str]:
        entries = faulty_entries(self.library)
        if mutate is not None:
            entries = mutate(entries)
        fmu = self.fmu(entries=entries)
        if raw is not None:
            fmu.write_bytes(raw(fmu.read_bytes()))
        extra = "\n".join(f'{k} = "{v}"' for k, v in plant.items())
        return ["run", str(self.scenario(fmu, extra_plant=extra))]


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
        if case.code == 2:
            assert not any(p.is_file() for p in out.rglob("*"))  # bad input writes no results


def test_no_faulty_fmu_makes_smcilc_exit_0():
    faults = [c for c in CASES if c.code == 3]
    assert len(faults) >= 15 and all(c.code != 0 for c in faults)


def test_a_second_run_into_the_same_out_is_refused(sandbox, capsys):
    work, _, _ = sandbox
    with ResultSet(work / "out"):
        assert main(["run", str(bundled_scenarios()["gantry_nominal_p"]), "--out", str(work / "out"), "--quiet"]) == 2
    assert "in use by another smcilc run" in capsys.readouterr().err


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
