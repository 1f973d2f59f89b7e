"""Verification certificate: checks, answers, co-simulated evidence and margins as plain data.

Files (:meth:`Certificate.save`)
--------------------------------
``certificate.json``
    ``format_version`` (3), ``passed`` (every required answer is ``yes``, and the campaign did not end
    above its initial RMS), ``required``, ``answers`` (:mod:`smcilc.optim.answers`, plus
    ``transient_growth``), ``law`` (the trial map certified, what the theorems hold for, the converged
    error floor, the ``learns`` settings), ``margins``, ``cosim`` (the co-simulated RMS trend), ``inputs``
    (every scalar input, the SHA-256 and shape of every array, ``inputs_sha256`` over both, ``versions``:
    numpy, casadi and the code, ``smcilc``: :func:`smcilc.cosim.version.code_version`) and ``checks``.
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
from numpy.typing import NDArray

import smcilc.optim.cosim_checks as cosim_checks
import smcilc.optim.gain_checks as gain_checks
import smcilc.optim.observer_checks as observer_checks
import smcilc.optim.theorem_checks as theorem_checks
from smcilc.cosim.io import CERTIFICATE_FORMAT, dumps, loads, to_json_data, write_text_atomic
from smcilc.cosim.version import code_version
from smcilc.optim.answers import ANSWERS, DEFAULT_REQUIRED, YES, decide, default_required, validate_required
from smcilc.optim.check import Check, not_applicable
from smcilc.optim.data import VerificationData, array_sha256, inputs_digest
from smcilc.optim.growth import TransientGrowth, dense_growth, toeplitz_growth
from smcilc.optim.map_checks import (
    CONVERGENCE,
    FREQUENCY,
    MAP_MONOTONE,
    check_convergence_map,
    check_frequency_map,
    check_monotone_map,
    check_well_posed_map,
    error_floor,
)
from smcilc.optim.operator_map import ToeplitzMap
from smcilc.optim.powers import MatrixPowers
from smcilc.optim.problem import PredictedRmsProblem, law_coefficient
from smcilc.optim.structured import predicted_rms_problem
from smcilc.optim.structured_checks import check_monotone_structured, check_theorem1_structured, powers_of
from smcilc.optim.trial_map import LiftedMap, TrialMap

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
    law : dict
        The law certified: ``name``, ``trial_map``, ``update``, ``scope`` (what the theorems hold for),
        ``linear_plant``, ``error_floor`` and the ``learning`` settings.
    """

    inputs: dict[str, Any]
    checks: list[Check]
    answers: dict[str, Any]
    required: tuple[str, ...] = DEFAULT_REQUIRED
    margins: dict[str, Any] = field(default_factory=dict)
    cosim: dict[str, Any] | None = None
    law: dict[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """True iff every required answer is ``yes`` and the campaign did not end above its initial RMS."""
        return not self.failures()

    def failures(self) -> list[str]:
        """Required answers that are not ``yes`` (``"name: answer"``), and a campaign that ended worse than it began."""
        out = [f"{n}: {self.answers[n]['answer']}" for n in self.required if self.answers[n]["answer"] != YES]
        ratio = (self.cosim or {}).get("final_over_initial")
        if isinstance(ratio, float) and ratio > 1.0:
            out.append(f"campaign: final RMS {ratio:.3g} x the initial")
        return out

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
            "law": to_json_data(self.law),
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
                       required=validate_required(d["required"]), margins=d["margins"], cosim=d["cosim"],
                       law=d["law"])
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
    """The predicted-RMS problem of a gamma-law on the data's trial 0 (default: the law that ran).

    The law that ran keeps its phase mode; another law (the design law of a convention) is taken in its
    reaching form.
    """
    law = law or data.law
    mode = data.mode if law == data.law else "reaching"
    return predicted_rms_problem(data.H, data.e0, law=law, alpha=data.alpha, rho=data.rho, mode=mode, K=data.K,
                                 z0=data.z0)


OPTIMUM = "optimum: closed form (32) vs CasADi/ipopt"
GAINS_USED = "gains used are the predicted-RMS optimum"
CONVENTION = "gains follow the design law's optimum (a convention, not an optimum of the law that runs)"


def _gain_checks(data: VerificationData) -> tuple[list[Check], PredictedRmsProblem | None]:
    """optimal / well_posed of a gamma-law: the optimum of the law that RUNS; a convention is only reported."""
    if not data.gamma_law:
        why = f"the {data.law} law has no learning gain gamma: its update is fixed by its design, not by (32)."
        return [not_applicable(OPTIMUM, "(32), (37)-(39)", "optimal", why),
                not_applicable(GAINS_USED, "(32), (34)", "optimal", why),
                not_applicable(CONVENTION, "(32)", None, why),
                not_applicable("paper (32) as printed: l* = Pi2/Pi vs the law's optimum", "(32), (34)", None,
                               why)], None
    law_problem = problem_for(data)
    sol = law_problem.solve()
    closed = gain_checks.closed_form_gains(data.H, data.e0, data.theta_hat0, law_coefficient(
        data.e0, data.law, data.alpha, data.rho, law_problem.mode))
    checks = [gain_checks.check_optimum(closed, sol, law_problem),
              gain_checks.check_gains_used(sol, law_problem, data.gamma, data.l, data.design_law)]
    design = data.design_law
    dclosed = closed
    if design is not None and design != data.law:  # reported (numpy closed form), never counted as optimal
        dclosed = gain_checks.closed_form_gains(data.H, data.e0, data.theta_hat0, law_coefficient(
            data.e0, design, data.alpha, data.rho, "reaching"))
        off = abs(data.gamma - sol.gamma) / abs(sol.gamma) if sol.gamma else math.inf
        follows = math.isfinite(dclosed.gamma) and abs(data.gamma - dclosed.gamma) <= 1e-6 * abs(dclosed.gamma)
        checks.append(Check(CONVENTION, "(32)", None, "pass" if follows else "fail",
                            {"design_law": design, "gamma_used": data.gamma, "gamma_design_law_closed_form":
                             dclosed.gamma, "gamma_opt_of_the_law_that_runs": sol.gamma,
                             "relative_distance_to_that_optimum": off}, 1e-6,
                            f"The gain is the {design} law's gamma* = {dclosed.gamma:.6g} (closed form), a convention "
                            + ("followed" if follows else "NOT followed")
                            + f"; the {data.law} law that runs has its own optimum gamma* = {sol.gamma:.6g}, "
                              f"{100 * off:.3g} % away, so `optimal` is about that one."))
    else:
        checks.append(not_applicable(CONVENTION, "(32)", None, "the gains were designed for the law that runs."
                                     if design is not None else "the gains were given explicitly."))
    checks += [gain_checks.check_well_posed(dclosed), gain_checks.check_paper_l_sign(closed, sol, law_problem)]
    return checks, law_problem


def _toeplitz_markov(data: VerificationData, delta: float) -> NDArray[np.float64] | None:
    """The Markov parameters when H is lower-triangular Toeplitz within the uncertainty (else None)."""
    if data.structured:
        return np.asarray(data.H.markov)
    Hm = np.asarray(data.H)
    tol = max(delta, 1e-12)
    if theorem_checks.toeplitz_deviation(Hm) > tol or theorem_checks.causality_deviation(Hm) > tol:
        return None
    return Hm[:, 0].copy()


def _error_follows_map(data: VerificationData, tm: TrialMap, delta: float) -> bool:
    """The error's map ``I - H K`` has the powers of ``M = I - K H`` (``U = I``).

    So for a scalar ``L`` and the symmetric maps (:attr:`TrialMap.error_map_is_trial_map`), and for a causal
    filter ``L`` on a lower-triangular Toeplitz ``H``: two lower-triangular Toeplitz matrices commute.
    """
    if tm.error_map_is_trial_map:
        return True
    return (tm.form == "filter" and tm.input_identity and tm.L.causal
            and _toeplitz_markov(data, delta) is not None)


@dataclass
class _MapResult:
    checks: list[Check]
    growth: TransientGrowth | None = None
    lifted: LiftedMap | None = None
    floor: dict[str, Any] | None = None
    convergence: Check | None = None
    monotone: Check | None = None
    frequency: Check | None = None
    why_no_updates: str | None = None
    operator: ToeplitzMap | None = None


def _map_checks(data: VerificationData, tm: TrialMap, delta: float) -> _MapResult:
    """converges / monotone / frequency / transient growth / floor (/ well_posed) on the law's trial map."""
    trials = None if data.e is None else int(data.e.shape[0])
    h = _toeplitz_markov(data, delta)
    if data.law == "armstrong":
        why = "the Armstrong-type law has no linear phase gamma e, which Theorem 1 and (19) are about."
        return _MapResult([not_applicable(theorem_checks.THEOREM1, "(17)", "converges", why),
                           not_applicable(theorem_checks.MONOTONE, "(19)", "monotone", why),
                           not_applicable(FREQUENCY, "|Q(1 - L G)|", None, why)])
    gamma = tm.gamma
    if gamma is not None and data.structured:  # P-form, Markov parameters: O(N) data only
        cpowers = powers_of(data.H, gamma)
        thm1 = check_theorem1_structured(data.H, gamma, delta, cpowers)
        diverges = thm1.values["rho_diagonal"] >= 1.0 and not thm1.values["relations_broken"]
        growth = toeplitz_growth(cpowers.first_column, trials, diverges, log_norm=cpowers.log_bound)
        mono = check_monotone_structured(data.H, gamma, delta)
        freq = check_frequency_map(tm, h, data.N, delta)
        floor = {"rms": 0.0, "over_initial": 0.0, "how": "Q = 1: no floor"} if thm1.status == "pass" else None
        return _MapResult([thm1, mono, freq], growth, None, floor, thm1, mono, freq,
                          operator=ToeplitzMap(tm, data.H))
    if data.structured:  # the law's map as an operator: O(N) data, no N x N matrix
        op = ToeplitzMap(tm, data.H)
        freq = check_frequency_map(tm, h, data.N, delta)
        if tm.form == "model_inverse" and not tm.Q.identity:
            why = (f"a Q-filtered model-inverse law above the dense limit (N = {data.N}): its norm is not bounded "
                   "by this version without the dense M")
            return _MapResult([not_applicable(CONVERGENCE, "rho(M)", "converges", why),
                               not_applicable(MAP_MONOTONE, "||M||_2", "monotone", why), freq,
                               not_applicable("design well-posed: the law's update is determined", "K H",
                                              "well_posed", why)], why_no_updates=why, frequency=freq)
        map_checks, growth, _ = op.checks(delta)
        conv, mono = map_checks[0], map_checks[1]
        r = data.e0 + (data.H.matvec(data.u[0]) if data.u is not None else 0.0)
        floor = op.floor(r, conv.status == "pass")
        return _MapResult([conv, mono, freq, map_checks[2]], growth, None, floor, conv, mono, freq, operator=op)
    Hc, _, _ = theorem_checks.causal_part(np.asarray(data.H), delta)
    if gamma is not None:  # P-form: the paper's Theorem 1 checks on I - gamma H
        A = np.eye(data.N) - gamma * Hc
        powers = MatrixPowers(A)
        thm1 = theorem_checks.check_theorem1(data.H, gamma, delta, powers)
        diverges = thm1.values["rho_diagonal"] >= 1.0 and not thm1.values["relations_broken"]
        growth = dense_growth(A, trials, diverges, powers)
        mono = theorem_checks.check_monotone(data.H, gamma, delta)
        freq = check_frequency_map(tm, h, data.N, delta)
        floor = {"rms": 0.0, "over_initial": 0.0, "how": "Q = 1: no floor"} if thm1.status == "pass" else None
        lifted = None if data.gamma_law else LiftedMap(tm, Hc)  # a P-form record of another law: its updates
        return _MapResult([thm1, mono, freq], growth, lifted, floor, thm1, mono, freq)
    lifted = LiftedMap(tm, Hc)
    M, KH = lifted.M, lifted.K @ Hc
    triangular = not np.any(np.triu(M, 1))
    powers = MatrixPowers(M, watch_diagonal=triangular)
    conv = check_convergence_map(M, KH, delta, powers)
    diverges = conv.values["rho"] >= 1.0 and not conv.values["relations_broken"]
    growth = dense_growth(M, trials, diverges, powers)
    mono = check_monotone_map(M, KH, delta, input_map_only=not _error_follows_map(data, tm, delta))
    freq = check_frequency_map(tm, h, data.N, delta)
    r = data.e0 + (Hc @ data.u[0] if data.u is not None else 0.0)
    floor = error_floor(lifted, r, conv.values["rho"])
    return _MapResult([conv, mono, freq, check_well_posed_map(lifted)], growth, lifted, floor, conv, mono, freq)


def _predicted_updates(data: VerificationData, tm: TrialMap, lifted: LiftedMap | None, why_not: str | None,
                       operator: ToeplitzMap | None = None
                       ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None, str | None]:
    """The law's ``u_(k+1)`` from the recorded ``u_k``, ``e_k``, ``theta_hat_k``, and the rounding allowed."""
    e, u = data.e, data.u
    if e is None or u is None or e.shape[0] < 2:
        return None, None, "fewer than two co-simulated trials."
    n_up = e.shape[0] - 1
    comp = np.zeros((n_up, data.N))
    if data.theta_hat is not None and data.l:
        comp = data.l * data.theta_hat[:n_up]
    cond, rel = 1.0, 100.0 * np.finfo(float).eps  # rounding of a direct solve: cond x eps
    if data.gamma_law:
        shapes = np.empty((n_up, data.N))
        for k in range(n_up):
            if data.law == "smc" and data.mode != "boundary_layer":  # Remark 7: reaching until the latch
                linear = data.linear_from is not None and k >= data.linear_from
                shapes[k] = e[k] if linear else law_coefficient(e[k], "smc", data.alpha)
            else:
                shapes[k] = law_coefficient(e[k], data.law, data.alpha, data.rho, data.mode)
        du = data.gamma * shapes + comp
    elif lifted is not None:
        du = u[:-1] @ (lifted.U - np.eye(data.N)).T + e[:-1] @ lifted.K.T + comp
        cond = lifted.normal_condition or 1.0
    elif operator is not None:
        try:
            du = np.array([operator.update(u[k], e[k]) - u[k] for k in range(n_up)]) + comp
        except ArithmeticError as exc:
            return None, None, f"the law's update could not be recomputed: {exc}."
        if tm.form != "filter":  # conjugate gradients to 1e-12 here and in the campaign: cond x 1e-12 each
            cond, rel = operator.condition_upper or 1.0, 20.0 * 1e-12
    else:
        return None, None, why_not or "the law's update is not available."
    predicted = u[:-1] + du
    scale = np.maximum.reduce([np.abs(u[:-1]).max(axis=1), np.abs(u[1:]).max(axis=1), np.abs(du).max(axis=1)])
    allowance = 1e-9 * scale + rel * cond * np.abs(du).max(axis=1) + 1e-300
    return predicted, allowance, None


def _scope(data: VerificationData, tm: TrialMap) -> str:
    """What the theorems of this certificate hold for."""
    parts = []
    if data.law == "armstrong":
        parts.append("the Armstrong-type law (a reconstruction) is nonlinear with no linear phase: convergence and "
                     "monotonicity are not certified, only the co-simulated campaign")
    elif tm.nonlinear:
        parts.append(f"the {data.law} law is nonlinear: converges, monotone and the transient growth certify its "
                     f"linear phase ({tm.describe()}); the reaching phase is checked against the co-simulation only")
    else:
        parts.append(f"the {data.law} law is linear: " + tm.describe())
    if not data.linear_plant:
        ident = data.identification
        parts.append(f"the plant is NONLINEAR (superposition error {ident['superposition_rel_error']:.3g}, threshold "
                     f"{ident['superposition_threshold']:.3g}; prediction error {ident['prediction_rel_error']:.3g}, "
                     f"threshold {ident['prediction_threshold']:.3g}): H is its local linearisation at the "
                     "identification amplitude, the theorems hold for that linearisation only, and their verdicts "
                     "are decided on H (the uncertainty measures the nonlinearity, not noise); whether the campaign "
                     "learned is `learns`")
    else:
        parts.append("the plant is linear within the identification uncertainty")
    return "; ".join(parts) + "."


def verify(data: VerificationData, require: tuple[str, ...] | list[str] | None = None) -> Certificate:
    """Run every check on ``data`` and return the certificate.

    Parameters
    ----------
    data : VerificationData
        Arrays and settings (:mod:`smcilc.optim.data`).
    require : sequence of str, optional
        Answers that must be ``yes`` for the certificate to pass (:data:`smcilc.optim.answers.ANSWERS`);
        default :func:`smcilc.optim.answers.default_required` of the law.

    Returns
    -------
    Certificate
    """
    required = default_required(data.gamma_law) if require is None else validate_required(require)
    delta = data.uncertainty
    delta_map = delta if data.linear_plant else 0.0  # a nonlinear plant: the theorems are about its linearisation
    tm = data.law_map
    checks, law_problem = _gain_checks(data)
    checks.append(observer_checks.check_observer_gains(data.K))
    mr = _map_checks(data, tm, delta_map)
    checks += mr.checks
    if data.law == "smc":
        checks.append(theorem_checks.check_theorem2(law_problem, data.gamma, data.l, delta_map))
    else:
        checks.append(not_applicable("Theorem 2 as printed: (17) and gamma < ||e0|| / ||m||", "(17), (31)",
                                     "paper_conditions", f"Theorem 2 is about the SMC law, not {data.law!r}."))

    outcome = cosim_checks.cosim_outcome(data.e, data.diverged_at) if data.e is not None else None
    tol = None
    if data.e is not None and data.u is not None and data.e.shape[0] >= 2:
        tol = cosim_checks.model_tolerance(data.H, data.e, data.u, data.theta, delta,
                                           data.identification.get("repeatability_max_abs", 0.0))
    if law_problem is not None:
        e1_hat = law_problem.evaluate(data.gamma, data.l)["e1_hat"]
        prediction = cosim_checks.check_prediction(data.H, data.e, data.u, data.theta, e1_hat, data.theta_hat0, tol)
    else:
        prediction = not_applicable("co-simulation: predicted e1_hat (34) vs co-simulated e1", "(34)",
                                    "cosim_consistent", "the law's every update is checked by its trial map instead.")
    predicted, allowance, why_updates = _predicted_updates(data, tm, mr.lifted, mr.why_no_updates, mr.operator)
    nominal = data.theta is not None and bool(np.all(data.theta == 0.0))
    why_trend = (None if nominal and _error_follows_map(data, tm, delta_map) else
                 "a disturbance enters every trial, so the error is not a power of the map." if not nominal else
                 "the error's map differs from the certified input map (Q != 1, or a filter L that does not "
                 "commute with H).")
    checks += [
        prediction,
        cosim_checks.check_lifted_model(data.H, data.e, data.u, data.theta, tol),
        cosim_checks.check_law_updates(data.u, predicted, allowance, why_updates),
        observer_checks.check_observer_recursion(data.theta, data.theta_hat, data.K, tol),
        cosim_checks.check_trend(outcome, mr.growth, why_trend, data.linear_from, data.e),
        cosim_checks.check_learns(outcome, data.tolerance, data.growth_bound, mr.floor),
    ]
    if "stepping_mismatch" in data.identification:  # the stepping self-check's warning stands
        checks.append(cosim_checks.check_stepping(data.identification["stepping_mismatch"]))
    answers: dict[str, Any] = {name: decide(checks, name) for name in ANSWERS}
    answers["transient_growth"] = (mr.growth.to_dict() if mr.growth is not None else
                                   {"factor": math.nan, "log10_factor": math.nan, "trial": None, "diverges": False,
                                    "detail": "not applicable"})
    freq = mr.frequency
    mono = mr.monotone
    if mono is not None and mono.status == "pass" and mono.values.get("max_multiplicative_uncertainty") is not None:
        tolerated, how = mono.values["max_multiplicative_uncertainty"], "||Delta||_2 of an input-multiplicative error"
    elif freq is not None and freq.status == "pass":
        tolerated = freq.values.get("max_multiplicative_uncertainty")
        how = f"|Delta(e^jw)| at every frequency, for trials of up to {data.N} samples"
    else:
        tolerated, how = None, "the learning is not monotone"
    thm1 = mr.convergence
    margins = {
        "identification_uncertainty": delta,
        "identification": data.identification or "not given (uncertainty taken as 0)",
        "converges_max_relative_error_of_CBu": (thm1.values.get("margin_relative_CBu")
                                                if thm1 is not None and thm1.status == "pass" else None),
        "monotone_max_multiplicative_uncertainty": tolerated,
        "monotone_uncertainty_measured_as": how,
        "model": "true plant G (1 + Delta), Delta causal LTI; rho depends only on Delta's feedthrough Delta_0",
    }
    law_record = {"name": data.law, "trial_map": tm.to_dict(), "update": tm.describe(), "scope": _scope(data, tm),
                  "map_symbol": "(I - gamma H)" if tm.gamma is not None else "M",
                  "linear_plant": data.linear_plant, "error_floor": mr.floor,
                  "learning": {"tolerance": data.tolerance, "growth_bound": data.growth_bound}}
    inputs = {**data.scalars(), "N": data.N, "arrays": data.array_records(), "arrays_file": ARRAYS_FILE,
              "inputs_sha256": data.digest(),
              "versions": {"numpy": np.__version__, "casadi": ca.__version__, "smcilc": code_version()}}
    return Certificate(inputs=inputs, checks=checks, answers=answers, required=required, margins=margins,
                       cosim=outcome, law=law_record)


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
    l_old, l_new = g_old.get("log10_factor"), g_new["log10_factor"]
    same = (isinstance(l_old, float) and isinstance(l_new, float)
            and (l_old == l_new or abs(l_old - l_new) <= 1e-6 * max(1.0, abs(l_new))))
    if g_old.get("trial") != g_new["trial"] or g_old.get("exact") != g_new.get("exact") or not (
            same or (isinstance(l_old, float) and math.isnan(l_old) and math.isnan(l_new))):
        differences.append(f"transient growth: stored 10^{l_old} at trial {g_old.get('trial')}, recomputed "
                           f"10^{l_new} at trial {g_new['trial']}")
    if stored_passed != again.passed:
        differences.append(f"passed: stored {stored_passed}, recomputed {again.passed}")
    return Recheck(stored, again, [], differences)
