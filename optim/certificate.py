"""Verification certificate: every check (gain, theorem and observer modules) as plain data.

JSON format
-----------
:meth:`Certificate.to_json` writes plain JSON (no pickle).  numpy arrays become
lists and numpy scalars Python numbers.  Non-finite floats, which plain JSON
cannot hold, are written as the strings ``"inf"``, ``"-inf"`` and ``"nan"``;
:meth:`Certificate.from_json` reads those three strings back as floats wherever
they appear in ``values``, ``tolerance`` and the numeric input fields.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from optim import gain_checks, observer_checks, theorem_checks
from optim.check import Check, from_jsonable, to_jsonable
from optim.problem import PhaseMode, PredictedRmsProblem, as_gain_vector

__all__ = ["Certificate", "CertificateInputs", "array_sha256", "verify"]

FORMAT_VERSION = 1


def array_sha256(a: ArrayLike) -> str:
    """SHA-256 of an array's shape and float64 little-endian bytes.

    Parameters
    ----------
    a : array_like
        Data to hash.

    Returns
    -------
    str
        Hex digest.
    """
    arr = np.ascontiguousarray(np.asarray(a, dtype="<f8"))
    h = hashlib.sha256(repr(arr.shape).encode())
    h.update(arr.tobytes())
    return h.hexdigest()


@dataclass
class CertificateInputs:
    """What a certificate was computed from.

    Attributes
    ----------
    scenario : str
        Scenario name (free text).
    N : int
        Trial length.
    alpha : float
        Exponent of ``sig_alpha``.
    rho : float or None
        Boundary-layer size.
    mode : str
        Phase mode of the problem.
    K : list of float
        Observer gains ``k_i``.
    z0 : dict
        Summary of ``z0``: ``norm``, ``min``, ``max`` and ``equals_K_e0``.
    gamma_used, l_used : float or None
        Gains being certified.
    hashes : dict
        SHA-256 of ``H``, ``e0``, ``K``, ``z0`` (and ``theta``/``theta_hat`` when
        given) plus any hashes supplied by the caller (e.g. the FMU).
    versions : dict
        Library versions used.
    """

    scenario: str
    N: int
    alpha: float
    rho: float | None
    mode: str
    K: list[float]
    z0: dict[str, Any]
    gamma_used: float
    l_used: float | None
    hashes: dict[str, str] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dict."""
        return to_jsonable(dict(self.__dict__))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CertificateInputs:
        """Build from :meth:`to_dict` output."""
        return cls(**from_jsonable(d))


@dataclass
class Certificate:
    """Outcome of :func:`verify`.

    Attributes
    ----------
    inputs : CertificateInputs
        What was verified.
    checks : list of Check
        All checks, in the order they ran.
    """

    inputs: CertificateInputs
    checks: list[Check]

    @property
    def passed(self) -> bool:
        """True iff every check passed."""
        return all(c.passed for c in self.checks)

    def failures(self) -> list[Check]:
        """Return the checks that failed."""
        return [c for c in self.checks if not c.passed]

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dict (see the module docstring for the format)."""
        return {
            "format_version": FORMAT_VERSION,
            "passed": self.passed,
            "inputs": self.inputs.to_dict(),
            "checks": [c.to_dict() for c in self.checks],
        }

    def to_json(self, indent: int | None = 2) -> str:
        """Serialise to plain JSON text.

        Parameters
        ----------
        indent : int or None
            Passed to :func:`json.dumps`.

        Returns
        -------
        str
            JSON document (strict: no NaN/Infinity literals).
        """
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> Certificate:
        """Read a certificate written by :meth:`to_json`.

        Parameters
        ----------
        text : str
            JSON document.

        Returns
        -------
        Certificate
            Equal to the certificate that was written.

        Raises
        ------
        ValueError
            If the format version is unknown.
        """
        d = json.loads(text)
        if d.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"unknown certificate format_version {d.get('format_version')!r}")
        return cls(
            inputs=CertificateInputs.from_dict(d["inputs"]),
            checks=[Check.from_dict(c) for c in d["checks"]],
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Certificate):
            return NotImplemented
        return self.to_dict() == other.to_dict()


def verify(
    H: ArrayLike,
    e0: ArrayLike,
    K: ArrayLike,
    z0: ArrayLike,
    alpha: float,
    rho: float | None,
    gamma_used: float,
    l_used: float | None,
    theta: ArrayLike | None = None,
    theta_hat: ArrayLike | None = None,
    inputs: dict[str, Any] | None = None,
    mode: PhaseMode | None = None,
    require_optimal: bool = True,
    rtol_exact: float = 1e-6,
    rtol_nlp: float = 1e-4,
) -> Certificate:
    """Run every check and return a certificate.

    Parameters
    ----------
    H : array_like
        Lifted lower-triangular Toeplitz matrix ``(N, N)``.
    e0 : array_like
        Trial-0 error.
    K : array_like
        Observer gains (scalar, vector or diagonal matrix).
    z0 : array_like
        Observer initial state; ``z0 = K e0`` gives the nominal one-gain problem.
    alpha : float
        Exponent, ``0 < alpha < 1``.
    rho : float or None
        Boundary-layer size.
    gamma_used, l_used : float
        Gains to certify (``l_used`` ignored in the one-gain case).
    theta, theta_hat : array_like, optional
        True disturbance differences and observer estimates over a campaign,
        shape ``(trials, N)``; enable the Lemma 1 checks.
    inputs : dict, optional
        ``scenario`` (str) and ``hashes`` (dict of extra hashes, e.g. the FMU's).
    mode : {"reaching", "boundary_layer"}, optional
        Phase mode; default ``"boundary_layer"`` if ``rho`` is given, else
        ``"reaching"``.
    require_optimal : bool
        Include the check that the gains used are the predicted-RMS optimum.
    rtol_exact, rtol_nlp : float
        Tolerances closed form vs exact and NLP vs exact.

    Returns
    -------
    Certificate
        Inputs summary and all checks.
    """
    info = dict(inputs or {})
    if mode is None:
        mode = "reaching" if rho is None else "boundary_layer"
    problem = PredictedRmsProblem(H, e0, K, z0, alpha, rho=rho, mode=mode)
    Hm, e = problem.H, problem.e0
    n = problem.N
    kv = as_gain_vector(K, n)
    z0v = problem.z0
    sol = problem.solve()
    closed = gain_checks.closed_form_gains(Hm, e, problem.theta_hat0, alpha, shape=problem.shape)
    l_eff = None if sol.one_gain else l_used

    out: list[Check] = []
    out.append(observer_checks.check_observer_gains(kv, n))
    out += gain_checks.check_closed_form(problem, sol, closed, rtol_exact, rtol_nlp)
    out.append(gain_checks.check_paper_l_sign(problem, sol, closed, rtol_exact))
    out.append(gain_checks.check_pi_nonzero(closed, sol))
    out.append(gain_checks.check_hessian_pd(sol))
    if require_optimal:
        out.append(gain_checks.check_gains_used(sol, gamma_used, l_eff, rtol_exact))
    out += theorem_checks.check_theorem1(Hm, gamma_used)
    out.append(theorem_checks.check_bound19(Hm, gamma_used))
    out += theorem_checks.check_theorem2(problem, gamma_used, l_eff)
    hashes = {"H": array_sha256(Hm), "e0": array_sha256(e), "K": array_sha256(kv),
              "z0": array_sha256(z0v)}
    if theta is not None and theta_hat is not None:
        out += observer_checks.check_lemma1(theta, theta_hat, kv)
        hashes["theta"] = array_sha256(theta)
        hashes["theta_hat"] = array_sha256(theta_hat)
    hashes.update({str(k): str(v) for k, v in dict(info.get("hashes", {})).items()})
    cin = CertificateInputs(
        scenario=str(info.get("scenario", "")),
        N=n,
        alpha=float(alpha),
        rho=None if rho is None else float(rho),
        mode=str(mode),
        K=[float(x) for x in kv],
        z0={"norm": float(np.linalg.norm(z0v)), "min": float(z0v.min()),
            "max": float(z0v.max()), "equals_K_e0": bool(sol.one_gain)},
        gamma_used=float(gamma_used),
        l_used=None if l_eff is None else float(l_eff),
        hashes=hashes,
        versions={"numpy": np.__version__, "casadi": ca.__version__},
    )
    return Certificate(inputs=cin, checks=out)
