"""Verification certificate: checks, answers, co-simulated evidence and margins as plain data.

Files (:meth:`Certificate.save`)
--------------------------------
``certificate.json``
    ``format_version`` (2), ``passed`` (every required answer is ``yes``), ``required``,
    ``answers`` (:mod:`smcilc.optim.answers`, plus ``transient_growth``), ``margins``, ``cosim``
    (the co-simulated RMS trend), ``inputs`` (every scalar input, the SHA-256 and shape of
    every array, ``inputs_sha256`` over both, ``versions``: numpy, casadi and the code, ``smcilc``:
    :func:`smcilc.cosim.version.code_version`) and ``checks``.
    Non-finite floats are the strings ``"inf"``, ``"-inf"``, ``"nan"`` (strict JSON).
``arrays.npz``
    The arrays the checks were computed from (:data:`smcilc.optim.data.ARRAY_FIELDS`), no pickles.

:func:`recheck` reads both, verifies every hash, recomputes every check without the FMU
and reports any status or answer it does not reproduce.  SHA-256 detects an edited array or
input; it is integrity, not a signature.
"""

from __future__ import annotations

import math
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

import smcilc.optim.cosim_checks as cosim_checks
import smcilc.optim.gain_checks as gain_checks
import smcilc.optim.observer_checks as observer_checks
import smcilc.optim.theorem_checks as theorem_checks
from smcilc.cosim.io import CERTIFICATE_FORMAT, dumps, loads, to_json_data, write_text_atomic
from smcilc.cosim.version import code_version
from smcilc.optim.answers import ANSWERS, DEFAULT_REQUIRED, YES, decide, validate_required
from smcilc.optim.check import Check, not_applicable
from smcilc.optim.data import VerificationData, array_sha256, inputs_digest
from smcilc.optim.powers import MatrixPowers, TransientGrowth, transient_growth
from smcilc.optim.problem import PredictedRmsProblem, law_coefficient
from smcilc.optim.structured import predicted_rms_problem
from smcilc.optim.structured_checks import (
    check_monotone_structured,
    check_theorem1_structured,
    powers_of,
    transient_growth_structured,
)

__all__ = ["Certificate", "Recheck", "problem_for", "recheck", "verify"]

ARRAYS_FILE = "arrays.npz"


@dataclass
class Certificate:
    """Outcome of :func:`verify`.

    Attributes
    ----------
    inputs : dict
        Scalar inputs, array hashes/shapes, ``inputs_sha256``, versions.
    checks : list of Check
        Every check, in the order it ran.
    answers : dict
        Answer name -> ``{answer, checks, detail}``; ``transient_growth`` -> ``{factor, trial, ...}``.
    required : tuple of str
        Answers that must be ``yes`` for :attr:`passed`.
    margins : dict
        Identification uncertainty and the largest multiplicative uncertainties that keep the
        verdicts.
    cosim : dict or None
        Co-simulated RMS trend (:func:`smcilc.optim.cosim_checks.cosim_outcome`).
    """

    inputs: dict[str, Any]
    checks: list[Check]
    answers: dict[str, Any]
    required: tuple[str, ...] = DEFAULT_REQUIRED
    margins: dict[str, Any] = field(default_factory=dict)
    cosim: dict[str, Any] | None = None

    @property
    def passed(self) -> bool:
        """True iff every required answer is ``yes`` (``n/a`` and ``undecided`` are not)."""
        return all(self.answers[name]["answer"] == YES for name in self.required)

    def failures(self) -> list[str]:
        """Required answers that are not ``yes``, as ``"name: answer"``."""
        return [f"{n}: {self.answers[n]['answer']}" for n in self.required if self.answers[n]["answer"] != YES]

    def check(self, name: str) -> Check:
        """The check called ``name``."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (module docstring)."""
        return {
            "format_version": CERTIFICATE_FORMAT,
            "passed": self.passed,
            "required": list(self.required),
            "answers": to_json_data(self.answers),
            "margins": to_json_data(self.margins),
            "cosim": to_json_data(self.cosim),
            "inputs": to_json_data(self.inputs),
            "checks": [c.to_dict() for c in self.checks],
        }

    def to_json(self, indent: int | None = 2) -> str:
        """Strict JSON text (no NaN/Infinity literals)."""
        return dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_json(cls, text: str) -> Certificate:
        """Read a certificate written by :meth:`to_json`.

        Raises
        ------
        ValueError
            On an unknown format version or missing sections.
        """
        d = loads(text)
        if d.get("format_version") != CERTIFICATE_FORMAT:
            raise ValueError(f"unknown certificate format_version {d.get('format_version')!r} "
                             f"(this version reads {CERTIFICATE_FORMAT})")
        try:
            return cls(inputs=d["inputs"], checks=[Check.from_dict(c) for c in d["checks"]], answers=d["answers"],
                       required=validate_required(d["required"]), margins=d["margins"], cosim=d["cosim"])
        except KeyError as exc:
            raise ValueError(f"certificate has no {exc.args[0]!r} section") from None

    def save(self, out_dir: str | Path, data: VerificationData) -> Path:
        """Write ``certificate.json`` and ``arrays.npz`` (atomically) into ``out_dir``.

        Raises
        ------
        ValueError
            If ``data`` is not what the certificate was computed from.
        """
        if data.digest() != self.inputs["inputs_sha256"]:
            raise ValueError("the data differ from the certificate's inputs")
        out = Path(out_dir)
        data.save_arrays(out / ARRAYS_FILE)
        return write_text_atomic(out / "certificate.json", self.to_json() + "\n")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Certificate):
            return NotImplemented
        return self.to_dict() == other.to_dict()


def problem_for(data: VerificationData, law: str | None = None) -> PredictedRmsProblem:
    """The predicted-RMS problem of ``law`` on the data's trial 0 (default: the design law, else the law run).

    The law that ran keeps its phase mode; another design law is taken in its reaching form.
    """
    law = law or data.design_law or data.law
    mode = data.mode if law == data.law else "reaching"
    return predicted_rms_problem(data.H, data.e0, law=law, alpha=data.alpha, rho=data.rho, mode=mode, K=data.K,
                                 z0=data.z0)


def verify(data: VerificationData, require: tuple[str, ...] | list[str] = DEFAULT_REQUIRED) -> Certificate:
    """Run every check on ``data`` and return the certificate.

    Parameters
    ----------
    data : VerificationData
        Arrays and settings (:mod:`smcilc.optim.data`).
    require : sequence of str
        Answers that must be ``yes`` for the certificate to pass (:data:`smcilc.optim.answers.ANSWERS`).

    Returns
    -------
    Certificate
    """
    required = validate_required(require)
    delta = data.uncertainty
    law_problem = problem_for(data, data.law)
    design_law = data.design_law or data.law
    design_problem = law_problem if design_law == data.law else problem_for(data)
    sol = design_problem.solve()
    shape = law_coefficient(data.e0, design_law, data.alpha, data.rho, design_problem.mode)
    closed = gain_checks.closed_form_gains(data.H, data.e0, data.theta_hat0, shape)

    checks: list[Check] = [
        gain_checks.check_optimum(closed, sol, design_problem),
        gain_checks.check_gains_used(sol, design_problem, data.gamma, data.l, data.design_law),
        gain_checks.check_well_posed(closed),
        gain_checks.check_paper_l_sign(closed, sol, design_problem),
        observer_checks.check_observer_gains(data.K),
    ]
    growth: TransientGrowth | None = None
    if data.law == "armstrong":
        why = "the Armstrong-type law has no linear phase gamma e, which Theorem 1 and (19) are about."
        thm1 = not_applicable(theorem_checks.THEOREM1, "(17)", "converges", why)
        checks += [thm1, not_applicable(theorem_checks.MONOTONE, "(19)", "monotone", why)]
    elif data.structured:  # Markov parameters: O(N) data only (smcilc.optim.structured)
        cpowers = powers_of(data.H, data.gamma)
        thm1 = check_theorem1_structured(data.H, data.gamma, delta, cpowers)
        diverges = thm1.values["rho_diagonal"] >= 1.0 and not thm1.values["relations_broken"]
        growth = transient_growth_structured(cpowers, diverges)
        checks += [thm1, check_monotone_structured(data.H, data.gamma, delta),
                   theorem_checks.check_frequency_domain(data.H, data.gamma, delta)]
    else:
        Hc, _, _ = theorem_checks.causal_part(data.H, delta)
        powers = MatrixPowers(np.eye(data.N) - data.gamma * Hc)
        thm1 = theorem_checks.check_theorem1(data.H, data.gamma, delta, powers)
        diverges = thm1.values["rho_diagonal"] >= 1.0 and not thm1.values["relations_broken"]
        growth = transient_growth(powers, diverges)
        checks += [thm1, theorem_checks.check_monotone(data.H, data.gamma, delta),
                   theorem_checks.check_frequency_domain(data.H, data.gamma, delta)]
    if data.law == "smc":
        checks.append(theorem_checks.check_theorem2(law_problem, data.gamma, data.l, delta))
    else:
        checks.append(not_applicable("Theorem 2 as printed: (17) and gamma < ||e0|| / ||m||", "(17), (31)",
                                     "paper_conditions", f"Theorem 2 is about the SMC law, not {data.law!r}."))

    outcome = cosim_checks.cosim_outcome(data.e, data.diverged_at) if data.e is not None else None
    tol = None
    if data.e is not None and data.u is not None and data.e.shape[0] >= 2:
        tol = cosim_checks.model_tolerance(data.H, data.e, data.u, data.theta, delta,
                                           data.identification.get("repeatability_max_abs", 0.0))
    e1_hat = law_problem.evaluate(data.gamma, data.l)["e1_hat"]
    nominal = data.theta is not None and bool(np.all(data.theta == 0.0))
    checks += [
        cosim_checks.check_prediction(data.H, data.e, data.u, data.theta, e1_hat, data.theta_hat0, tol),
        cosim_checks.check_lifted_model(data.H, data.e, data.u, data.theta, tol),
        observer_checks.check_observer_recursion(data.theta, data.theta_hat, data.K, tol),
        cosim_checks.check_outcome(outcome, thm1, growth, nominal, data.linear_from, data.e)
        if growth is not None else not_applicable("co-simulation: RMS trend consistent with the convergence verdict",
                                                  "(17)", "cosim_consistent", "no convergence verdict for this law."),
    ]
    if "stepping_mismatch" in data.identification:  # the stepping self-check's warning stands
        checks.append(cosim_checks.check_stepping(data.identification["stepping_mismatch"]))
    answers: dict[str, Any] = {name: decide(checks, name) for name in ANSWERS}
    answers["transient_growth"] = (growth.to_dict() if growth is not None
                                   else {"factor": math.nan, "trial": None, "detail": "not applicable"})
    freq = next(c for c in checks if c.name.startswith("frequency domain")) if growth is not None else None
    margins = {
        "identification_uncertainty": delta,
        "identification": data.identification or "not given (uncertainty taken as 0)",
        "converges_max_relative_error_of_CBu": thm1.values.get("margin_relative_CBu") if thm1.status == "pass"
        else None,
        "monotone_max_multiplicative_uncertainty": (freq.values.get("max_multiplicative_uncertainty")
                                                    if freq is not None and freq.status == "pass" else None),
        "model": "true plant G (1 + Delta), Delta causal LTI; rho depends only on Delta's feedthrough Delta_0",
    }
    inputs = {**data.scalars(), "N": data.N, "arrays": data.array_records(), "arrays_file": ARRAYS_FILE,
              "inputs_sha256": data.digest(),
              "versions": {"numpy": np.__version__, "casadi": ca.__version__, "smcilc": code_version()}}
    return Certificate(inputs=inputs, checks=checks, answers=answers, required=required, margins=margins,
                       cosim=outcome)


@dataclass
class Recheck:
    """Outcome of :func:`recheck`.

    Attributes
    ----------
    stored : Certificate
        The certificate read from disk.
    recomputed : Certificate or None
        Recomputed from the saved arrays (``None`` when an integrity problem stopped it).
    problems : list of str
        Integrity problems (an array or input whose hash differs).
    differences : list of str
        Statuses, decided flags or answers the recomputation does not reproduce.
    """

    stored: Certificate
    recomputed: Certificate | None
    problems: list[str]
    differences: list[str]

    @property
    def ok(self) -> bool:
        """True iff the files are intact and every status and answer is reproduced."""
        return not self.problems and not self.differences


def _arrays_path(cert_path: Path, name) -> Path:
    """The arrays file a certificate names: a plain file name in the certificate's own folder, nothing else."""
    if not isinstance(name, str) or name in ("", ".", "..") or Path(name).name != name or "\\" in name:
        raise ValueError(f"{cert_path}: 'inputs.arrays_file' {name!r} is not a plain file name; --recheck reads the "
                         "arrays only from the certificate's own folder")
    path = cert_path.parent / name
    if path.is_symlink():
        raise ValueError(f"{path}: is a symbolic link; --recheck reads the arrays only from a file in the "
                         "certificate's own folder")
    return path


def recheck(path: str | Path) -> Recheck:
    """Recompute a saved certificate from the arrays beside it.

    Parameters
    ----------
    path : str or path-like
        ``DIR/certificate.json`` written by :meth:`Certificate.save`.

    Returns
    -------
    Recheck

    Raises
    ------
    ValueError
        If the certificate or its arrays file cannot be read.
    """
    cert_path = Path(path)
    try:
        text = cert_path.read_text(encoding="utf-8")
        doc = loads(text)
        if not isinstance(doc, dict):
            raise ValueError(f"a JSON {type(doc).__name__}, not a certificate object")
        stored, stored_passed = Certificate.from_json(text), doc.get("passed")
        records = stored.inputs.get("arrays", {}) if isinstance(stored.inputs, dict) else None
        if not isinstance(records, dict) or not all(isinstance(r, dict) and isinstance(r.get("sha256"), str)
                                                    for r in records.values()):
            raise ValueError("its 'inputs' section is not a table of scalars and array records")
    except (OSError, ValueError, TypeError, AttributeError) as exc:  # JSONDecodeError, UnicodeDecodeError: ValueError
        raise ValueError(f"{cert_path}: cannot read the certificate: {exc}") from None
    inp = stored.inputs
    arrays_path = _arrays_path(cert_path, inp.get("arrays_file", ARRAYS_FILE))
    try:
        arrays = VerificationData.load_arrays(arrays_path)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise ValueError(f"{arrays_path}: cannot read the certificate's arrays: {exc}") from None
    records = inp.get("arrays", {})
    problems = [f"{arrays_path}: array {name!r} is missing" for name in records if name not in arrays]
    problems += [f"{arrays_path}: array {name!r} is not in the certificate" for name in arrays if name not in records]
    problems += [f"{arrays_path}: array {name!r} was edited (sha256 {array_sha256(a)[:12]}... differs from the "
                 f"certificate's {records[name]['sha256'][:12]}...)"
                 for name, a in arrays.items() if name in records and array_sha256(a) != records[name]["sha256"]]
    scalar_keys = [k for k in inp if k not in ("N", "arrays", "arrays_file", "inputs_sha256", "versions")]
    scalars = {k: inp[k] for k in scalar_keys}
    if inputs_digest(scalars, records) != inp.get("inputs_sha256"):
        problems.append(f"{cert_path}: the inputs were edited (inputs_sha256 differs)")
    if problems:
        return Recheck(stored, None, problems, [])
    try:
        data = VerificationData.from_saved(scalars, arrays)
    except (TypeError, ValueError) as exc:  # intact hashes over inputs that are not verification data
        raise ValueError(f"{cert_path}: the certificate's inputs are not verification data: {exc}") from None
    again = verify(data, stored.required)
    differences = []
    old = {c.name: c for c in stored.checks}
    for c in again.checks:
        o = old.pop(c.name, None)
        if o is None:
            differences.append(f"check {c.name!r} is not in the stored certificate")
        elif (o.status, o.decided) != (c.status, c.decided):
            differences.append(f"check {c.name!r}: stored {o.status}{'' if o.decided else ' (undecided)'}, "
                               f"recomputed {c.status}{'' if c.decided else ' (undecided)'}")
    differences += [f"check {name!r} of the stored certificate was not recomputed" for name in old]
    for name in ANSWERS:
        a, b = stored.answers.get(name, {}).get("answer"), again.answers[name]["answer"]
        if a != b:
            differences.append(f"answer {name}: stored {a}, recomputed {b}")
    g_old, g_new = stored.answers.get("transient_growth", {}), again.answers["transient_growth"]
    f_old, f_new = g_old.get("factor"), g_new["factor"]
    if g_old.get("trial") != g_new["trial"] or not (f_old == f_new or (
            isinstance(f_old, float) and math.isfinite(f_old) and abs(f_old - f_new) <= 1e-6 * abs(f_new))):
        differences.append(f"transient growth: stored {f_old} at trial {g_old.get('trial')}, recomputed "
                           f"{f_new} at trial {g_new['trial']}")
    if stored_passed != again.passed:
        differences.append(f"passed: stored {stored_passed}, recomputed {again.passed}")
    return Recheck(stored, again, [], differences)
