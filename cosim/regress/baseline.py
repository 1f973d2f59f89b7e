"""The case folder: what a case produced, as plain files (a baseline is one of these per case).

``DIR/<case>/`` holds

``rms.csv``
    ``iteration,rms``: the RMS tracking error of every trial run; a plant with several outputs adds one column
    per output, ``rms_1 .. rms_p`` (in the order of ``plant.output``, as in ``metrics.csv``).
``input.csv``
    ``sample,u``: the learned input, i.e. the input u(0..N-1) of the last trial run; with several inputs
    ``sample,u_1 .. u_m`` (in the order of ``plant.input``).
``record.json``
    ``format_version``, ``case``, ``status`` (``ok`` or ``error``), ``scenario`` (``source``, ``hash`` and
    the ``resolved`` scenario the hash is taken of), ``summary`` (initial/final/min RMS, trials to 10 % and
    1 %, trials run, ``diverged_at``), ``plant`` (the fingerprint record), ``gains`` (``gamma``, ``l``) and
    ``certificate`` (``passed``, ``answers``, ``failed_answers`` and ``checks``: name -> status) or null without
    verification; an errored case has ``error``
    (``kind``, ``message``) instead of results.
``plant.csv``
    The plant fingerprint's values (:mod:`smcilc.cosim.regress.fingerprint`): ``index,markov`` (the identified
    Markov parameters of a Toeplitz H) or ``column,norm`` (a dense H's column 2-norms); what they are, and the
    structure, relative degree, norms, noise threshold and sha256 of H, in ``record.json``'s ``plant``.
``sidecar.json``
    Where the numbers come from: tool, fmpy, numpy and Python versions, platform, and the FMU (file name,
    model name, FMI version, sha256).

Every file is written atomically and files of earlier runs that this run does not write are removed,
so ``--update-baseline`` gives a clean ``git diff``.  Floats are written with ``repr`` (exact round trip); the JSON
files follow :mod:`smcilc.cosim.io`'s rule (a non-finite float is ``"inf"``, ``"-inf"`` or ``"nan"``, ``null`` a
missing value).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.io import BASELINE_FORMAT, FileFormatError, read_csv, read_json, write_json, write_text_atomic
from smcilc.cosim.regress.fingerprint import FINGERPRINT_KINDS

READ_FORMATS = (1, 2)
"""Baseline formats read: 2 has the plant fingerprint (``plant.csv``, record ``plant``), 1 is read without one."""
RMS_FILE, INPUT_FILE, RECORD_FILE, SIDECAR_FILE, PLANT_FILE = ("rms.csv", "input.csv", "record.json", "sidecar.json",
                                                               "plant.csv")
CASE_FILES = (RMS_FILE, INPUT_FILE, PLANT_FILE, RECORD_FILE, SIDECAR_FILE)


class BaselineError(InputError):
    """A case folder (baseline or result) is missing a file or holds something malformed."""


@dataclass(frozen=True, eq=False)
class CaseData:
    """One case's results as compared and stored.

    Attributes
    ----------
    name : str
    record : dict
        The content of ``record.json``.
    rms : ndarray
        RMS per trial (over every output).
    u : ndarray
        The learned input (last trial), samples 0..N-1: shape (N,), or (N, m) with several inputs.
    sidecar : dict
        The content of ``sidecar.json``.
    plant : ndarray
        The plant fingerprint's values (empty without a fingerprint; its record is ``record["plant"]``).
    channel_rms : ndarray
        RMS per trial of each output, shape (K, p), for a plant with several outputs; (K, 0) otherwise.
    """

    name: str
    record: dict
    rms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    u: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sidecar: dict = field(default_factory=dict)
    plant: np.ndarray = field(default_factory=lambda: np.zeros(0))
    channel_rms: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def ok(self) -> bool:
        return self.record.get("status") == "ok"


def _csv_text(header: tuple[str, ...], values: np.ndarray) -> str:
    """``header`` and one row per entry of ``values`` (K,) or (K, c): its index, then its value(s)."""
    rows = np.asarray(values, dtype=float).reshape(len(values), -1).tolist()
    lines = [",".join(header)] + [",".join([repr(i), *(repr(x) for x in row)]) for i, row in enumerate(rows)]
    return "\n".join(lines) + "\n"


def _channel_columns(prefix: str, count: int) -> tuple[str, ...]:
    return tuple(f"{prefix}_{i + 1}" for i in range(count))


def write_case(directory: str | Path, data: CaseData) -> Path:
    """Write a case folder (see the module docstring); returns the folder."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    written = [RECORD_FILE]
    if data.ok:
        rms, per_output = np.asarray(data.rms, dtype=float), np.asarray(data.channel_rms, dtype=float)
        outputs = per_output.shape[1] if per_output.size else 0
        table = np.column_stack([rms, per_output]) if outputs else rms
        write_text_atomic(out / RMS_FILE, _csv_text(("iteration", "rms", *_channel_columns("rms", outputs)), table))
        u = np.asarray(data.u, dtype=float)
        inputs = _channel_columns("u", u.shape[1]) if u.ndim == 2 else ("u",)
        write_text_atomic(out / INPUT_FILE, _csv_text(("sample", *inputs), u))
        write_json(out / SIDECAR_FILE, data.sidecar)
        written = [RMS_FILE, INPUT_FILE, SIDECAR_FILE, RECORD_FILE]
        if data.record.get("plant") is not None:
            header = FINGERPRINT_KINDS[data.record["plant"]["structure"]]
            values = np.asarray(data.plant, dtype=float)
            write_text_atomic(out / PLANT_FILE, _csv_text(header, values))
            written.append(PLANT_FILE)
    write_json(out / RECORD_FILE, {"format_version": BASELINE_FORMAT, "case": data.name, **data.record})
    for stale in out.iterdir():
        if stale.is_file() and stale.name not in written:
            stale.unlink()
    return out


def _read_json(path: Path) -> dict:
    try:
        data = read_json(path)
    except FileFormatError as exc:
        raise BaselineError(str(exc)) from None
    if not isinstance(data, dict):
        raise BaselineError(f"{path}: expected a JSON object")
    return data


def _read_columns(path: Path, count: str, forms: str, fits) -> tuple[tuple[str, ...], np.ndarray]:
    """The header after the first column and the values (K, c) of a CSV whose first column ``count`` counts
    0, 1, 2, ...; ``fits(names)`` says whether the other columns are as expected (``forms`` says what is)."""
    try:
        table = read_csv(path)
        names = table.header[1:]
        if table.header[0] != count or not fits(names):
            raise FileFormatError(path, f"expected the header {forms}, found {','.join(table.header)!r}")
        counts = table.floats(count)
        values = np.column_stack([table.floats(name) for name in names]) if table.rows else None
    except FileFormatError as exc:
        raise BaselineError(str(exc)) from None
    if values is None:
        raise BaselineError(f"{path}: no data rows")
    if not np.array_equal(counts, np.arange(len(values))):
        raise BaselineError(f"{path}: column '{count}' must count 0..{len(values) - 1} in order")
    return names, values


def read_case(directory: str | Path) -> CaseData:
    """Read a case folder written by :func:`write_case`.

    Raises
    ------
    BaselineError
        Naming the file and what is wrong.
    """
    root = Path(directory)
    record = _read_json(root / RECORD_FILE)
    if record.get("format_version") not in READ_FORMATS:
        raise BaselineError(f"{root / RECORD_FILE}: key 'format_version': expected one of "
                            f"{', '.join(map(str, READ_FORMATS))}, found {record.get('format_version')!r}")
    for key in ("case", "status", "scenario"):
        if key not in record:
            raise BaselineError(f"{root / RECORD_FILE}: missing key '{key}'")
    name = record.pop("case")
    record.pop("format_version")
    if record["status"] != "ok":
        return CaseData(name, record)
    for key in ("summary", "gains"):
        if not isinstance(record.get(key), dict):
            raise BaselineError(f"{root / RECORD_FILE}: missing object '{key}'")
    _, rms = _read_columns(root / RMS_FILE, "iteration", "iteration,rms (then rms_1,..,rms_p: one per output)",
                           lambda names: names[:1] == ("rms",) and names[1:] == _channel_columns("rms", len(names) - 1))
    names, u = _read_columns(root / INPUT_FILE, "sample", "sample,u (or sample,u_1,..,u_m: one per input)",
                             lambda names: names == ("u",) or names == _channel_columns("u", max(len(names), 2)))
    rms, per_output = rms[:, 0], rms[:, 1:]
    u = u[:, 0] if names == ("u",) else u
    plant = np.zeros(0)
    fingerprint = record.get("plant")
    if fingerprint is not None:
        if not isinstance(fingerprint, dict) or fingerprint.get("structure") not in FINGERPRINT_KINDS:
            raise BaselineError(f"{root / RECORD_FILE}: key 'plant.structure': expected one of "
                                f"{', '.join(FINGERPRINT_KINDS)}, found {fingerprint!r:.80}")
        header = FINGERPRINT_KINDS[fingerprint["structure"]]
        _, values = _read_columns(root / PLANT_FILE, header[0], ",".join(header),
                                  lambda names, value=header[1]: names == (value,))
        plant = values[:, 0]
    return CaseData(name, record, rms, u, _read_json(root / SIDECAR_FILE), plant=plant, channel_rms=per_output)


def baseline_cases(directory: str | Path) -> list[str]:
    """Names of the case folders in a baseline folder (those holding a ``record.json``)."""
    root = Path(directory)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / RECORD_FILE).is_file())
