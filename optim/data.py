"""What a certificate is computed from: plain arrays and scalars, hashed and saved beside it.

:class:`VerificationData` holds every input of :func:`smcilc.optim.verify`.  The arrays are saved
to ``arrays.npz`` beside ``certificate.json`` (:meth:`VerificationData.save_arrays`) with
the SHA-256 of each array in the certificate, so ``smcilc verify --recheck`` recomputes every
check without the FMU and detects an edited array.

Identification uncertainty
--------------------------
``uncertainty`` is one relative number ``delta`` bounding how wrong the identified ``H`` may
be: the largest of the superposition error, the prediction error (both relative, from the
identification's extra trials), ``2 * repeatability / (amplitude * max|H|)`` (an impulse
column is the difference of two trials, each off by the repeatability) and, for an ``H``
identified as Toeplitz from one impulse, the error of the impulse shifted to ``N // 2``
(relative to ``max|H|``: how far the plant is from time invariance).  Verdicts whose
margin does not exceed what ``delta`` can change are reported as undecided.
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from smcilc.cosim.io import atomic_path, dumps, loads
from smcilc.optim.problem import LAWS, as_gain_vector
from smcilc.optim.structured import as_lifted, is_structured, lifted_max_abs
from smcilc.optim.trial_map import TrialMap, gamma_map, parse_trial_map

__all__ = ["ARRAY_FIELDS", "DEFAULT_GROWTH_BOUND", "DEFAULT_TOLERANCE", "VerificationData", "array_sha256",
           "inputs_digest"]

ARRAY_FIELDS = ("H", "e0", "K", "z0", "e", "u", "theta", "theta_hat")
_IDENT_KEYS = ("superposition_rel_error", "prediction_rel_error", "repeatability_max_abs", "amplitude",
               "shifted_impulse_rel_error", "superposition_threshold", "prediction_threshold",
               "stepping_mismatch")
DEFAULT_TOLERANCE = 1e-3
"""``learns``: the campaign must reach this fraction of its initial RMS (above a Q-filtered law's floor)."""
DEFAULT_GROWTH_BOUND = 10.0
"""``learns``: the campaign's RMS may never exceed this multiple of its initial RMS."""
_LAW_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def array_sha256(a: Any) -> str:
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


def inputs_digest(scalars: dict[str, Any], array_records: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of the scalar inputs and the array records."""
    text = dumps({"scalars": scalars, "arrays": array_records}, indent=None, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _vec(name: str, x: Any, n: int) -> NDArray[np.float64]:
    v = np.array(x, dtype=float).reshape(-1)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite vector of length {n}, got shape {np.shape(x)}")
    return v


def _trials(name: str, x: Any, n: int, allow_nan: bool) -> NDArray[np.float64]:
    a = np.atleast_2d(np.array(x, dtype=float))
    if a.ndim != 2 or a.shape[1] != n or a.shape[0] < 1:
        raise ValueError(f"{name} must have shape (trials, {n}), got {np.shape(x)}")
    if not allow_nan and not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


@dataclass
class VerificationData:
    """Every input of a certificate.

    Attributes
    ----------
    H : numpy.ndarray or ToeplitzLinearOperator
        Identified lifted matrix ``(N, N)`` (lower-triangular for a causal plant), or the Markov
        parameters ``(N,)`` of a lower-triangular Toeplitz ``H`` (an LTI plant): then ``H`` becomes a
        :class:`smcilc.optim.structured.ToeplitzLinearOperator`, ``arrays.npz`` holds the ``N`` parameters and
        every check runs on O(N) data (:mod:`smcilc.optim.structured`).
    e0 : numpy.ndarray
        Trial-0 error ``e(1..N, 0)``.
    law : str
        The law that ran: a gamma-law (``"smc"``, ``"armstrong"``, ``"p"``: Theorems 1-3 apply) or any other
        law described by its ``trial_map`` (``"norm_optimal"``, a Q-filtered or model-inverse law, ...).
    gamma : float or None
        Learning gain used (a gamma-law; ``None`` for the others).
    l : float or None
        Compensation gain used (``None`` without an observer).
    alpha, rho : float or None
        Exponent of ``sig^alpha`` and boundary-layer size.
    mode : {"reaching", "boundary_layer"}
        How the ``smc`` law acts on trial 0 (Remark 7's rule is reaching on trial 0).
    design_law : str or None
        The law whose predicted error the gains were designed to minimise (``None``: the
        gains were given explicitly); e.g. P-ILC with the proposed law's ``gamma*`` has
        ``law = "p"``, ``design_law = "smc"``.
    K, z0 : numpy.ndarray or None
        Observer gains and initial state (``None`` without an observer).
    e, u : numpy.ndarray or None
        Co-simulated errors and inputs of every trial, ``(trials, N)``; ``e[0] == e0``.
    theta : numpy.ndarray or None
        True ``theta_k = omega_k - omega_(k+1)`` per trial (``nan`` rows where not measured);
        zeros for a campaign without disturbance.
    theta_hat : numpy.ndarray or None
        Observer estimates per trial (with an observer).
    diverged_at : int or None
        Trial at which the campaign stopped as diverged.
    linear_from : int or None
        First trial from which every later trial used the linear law ``gamma e`` (P-ILC: 0;
        SMC: its first sliding trial; ``None`` if never).
    identification : dict
        ``superposition_rel_error``, ``prediction_rel_error``, ``repeatability_max_abs``,
        ``amplitude``, (Toeplitz H) ``shifted_impulse_rel_error`` and the ``superposition_threshold`` and
        ``prediction_threshold`` beyond which the plant is nonlinear (empty: uncertainty not known, taken
        as 0 and said so; without thresholds the plant is taken as linear); ``stepping_mismatch`` only while
        the stepping self-check's warning stands (identification's first trial differs from plain fmpy stepping
        of a fresh instance: the difference over its allowance, > 1).
    trial_map : dict or None
        The law's trial-to-trial map (:mod:`smcilc.optim.trial_map`); a gamma-law's is ``gamma e`` when
        not given (``"nonlinear": true`` for smc and armstrong).
    tolerance : float
        ``learns``: the fraction of the initial RMS the campaign must reach (plus a law's error floor).
    growth_bound : float
        ``learns``: the multiple of the initial RMS the campaign's RMS may never exceed.
    scenario : str
        Scenario name.
    hashes : dict
        Extra hashes supplied by the caller (FMU, scenario file).
    """

    H: NDArray[np.float64]
    e0: NDArray[np.float64]
    law: str
    gamma: float | None
    l: float | None = None  # noqa: E741 -- the paper's name
    alpha: float | None = None
    rho: float | None = None
    mode: str = "reaching"
    design_law: str | None = None
    K: NDArray[np.float64] | None = None
    z0: NDArray[np.float64] | None = None
    e: NDArray[np.float64] | None = None
    u: NDArray[np.float64] | None = None
    theta: NDArray[np.float64] | None = None
    theta_hat: NDArray[np.float64] | None = None
    diverged_at: int | None = None
    linear_from: int | None = None
    identification: dict[str, float] = field(default_factory=dict)
    scenario: str = ""
    hashes: dict[str, str] = field(default_factory=dict)
    trial_map: dict[str, Any] | None = None
    tolerance: float = DEFAULT_TOLERANCE
    growth_bound: float = DEFAULT_GROWTH_BOUND

    def __post_init__(self) -> None:
        self.H = as_lifted(self.H)
        n = self.H.shape[0]
        self.e0 = _vec("e0", self.e0, n)
        if not isinstance(self.law, str) or not _LAW_NAME.match(self.law):
            raise ValueError(f"law must be a law name (lower case, digits, _), got {self.law!r}")
        if self.design_law is not None and self.design_law not in LAWS:
            raise ValueError(f"design_law must be one of {LAWS} or None, got {self.design_law!r}")
        if self.law in LAWS or self.gamma is not None:
            if self.gamma is None:
                raise ValueError(f"the {self.law} law needs its learning gain gamma")
            self.gamma = float(self.gamma)
            if not math.isfinite(self.gamma):
                raise ValueError(f"gamma must be finite, got {self.gamma}")
        if self.trial_map is None and self.law not in LAWS:
            raise ValueError(f"the {self.law} law needs its trial_map (optim.trial_map); only the gamma-laws "
                             f"{', '.join(LAWS)} have a default")
        if self.trial_map is not None:
            parse_trial_map(self.trial_map)  # ValueError naming the key
            self.trial_map = loads(dumps(self.trial_map))  # plain data (hashed with the scalars)
        for name in ("tolerance", "growth_bound"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < float(v) < math.inf):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
            setattr(self, name, float(v))
        if self.growth_bound < 1.0:
            raise ValueError(f"growth_bound must be >= 1 (a multiple of the initial RMS), got {self.growth_bound}")
        if (self.K is None) != (self.z0 is None):
            raise ValueError("give both observer gains K and initial state z0, or neither (no observer)")
        if self.K is not None:
            self.K = as_gain_vector(self.K, n)
            self.z0 = _vec("z0", np.broadcast_to(np.asarray(self.z0, dtype=float), (n,)), n)
            self.l = 0.0 if self.l is None else float(self.l)
        elif self.l not in (None, 0.0):
            raise ValueError("a compensation gain l needs an observer (K, z0)")
        else:
            self.l = None
        for name in ("e", "u"):
            if getattr(self, name) is not None:
                setattr(self, name, _trials(name, getattr(self, name), n, allow_nan=False))
        if self.e is not None and not np.array_equal(self.e[0], self.e0):
            raise ValueError("e[0] must equal e0 (the co-simulated trial-0 error)")
        if self.u is not None and (self.e is None or self.u.shape != self.e.shape):
            raise ValueError("u must have the shape of e (one input per co-simulated trial)")
        for name in ("theta", "theta_hat"):
            if getattr(self, name) is not None:
                setattr(self, name, _trials(name, getattr(self, name), n, allow_nan=True))
        if self.theta_hat is not None and self.K is None:
            raise ValueError("theta_hat needs an observer (K, z0)")
        unknown = sorted(set(self.identification) - set(_IDENT_KEYS))
        if unknown:
            raise ValueError(f"unknown identification keys {unknown}; allowed: {', '.join(_IDENT_KEYS)}")
        self.identification = {k: float(v) for k, v in self.identification.items()}

    @property
    def N(self) -> int:
        """Trial length."""
        return int(self.H.shape[0])

    @property
    def has_observer(self) -> bool:
        """True when observer gains are given."""
        return self.K is not None

    @property
    def theta_hat0(self) -> NDArray[np.float64]:
        """``K e0 - z0`` (zeros without an observer)."""
        return self.K * self.e0 - self.z0 if self.K is not None else np.zeros(self.N)

    @property
    def uncertainty(self) -> float:
        """Relative identification uncertainty ``delta`` of ``H`` (module docstring)."""
        ident = self.identification
        rep = ident.get("repeatability_max_abs", 0.0)
        amp = ident.get("amplitude", 1.0)
        scale = lifted_max_abs(self.H) or 1.0
        return float(max(ident.get("superposition_rel_error", 0.0), ident.get("prediction_rel_error", 0.0),
                         ident.get("shifted_impulse_rel_error", 0.0), 2.0 * rep / (amp * scale)))

    @property
    def law_map(self) -> TrialMap:
        """The law's trial map: its record, or a gamma-law's ``gamma e`` (nonlinear for smc, armstrong)."""
        if self.trial_map is not None:
            return parse_trial_map(self.trial_map)
        return gamma_map(self.gamma, nonlinear=self.law != "p")

    @property
    def gamma_law(self) -> bool:
        """A law of the paper with a learning gain gamma (Theorems 1-3 and the predicted-RMS optimum apply)."""
        return self.law in LAWS

    @property
    def linear_plant(self) -> bool:
        """False when the identification's superposition or prediction error exceeds its threshold."""
        ident = self.identification
        return all(ident[err] <= ident[thr] for err, thr in (("superposition_rel_error", "superposition_threshold"),
                                                             ("prediction_rel_error", "prediction_threshold"))
                   if err in ident and thr in ident)

    @property
    def structured(self) -> bool:
        """True when ``H`` is given by its Markov parameters."""
        return is_structured(self.H)

    def arrays(self) -> dict[str, NDArray[np.float64]]:
        """The arrays that are present, by name (a structured ``H`` as its Markov parameters)."""
        out = {name: getattr(self, name) for name in ARRAY_FIELDS if getattr(self, name) is not None}
        if self.structured:
            out["H"] = np.asarray(self.H.markov)
        return out

    def scalars(self) -> dict[str, Any]:
        """Every non-array input (JSON-able)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ARRAY_FIELDS}

    def array_records(self) -> dict[str, dict[str, Any]]:
        """SHA-256 and shape of each present array."""
        return {name: {"sha256": array_sha256(a), "shape": list(a.shape)} for name, a in self.arrays().items()}

    def digest(self) -> str:
        """SHA-256 over every scalar input and every array's hash: the certificate's ``inputs_sha256``."""
        return inputs_digest(self.scalars(), self.array_records())

    def save_arrays(self, path: str | Path) -> Path:
        """Write the arrays to ``path`` atomically (``.npz``, no pickles); returns ``path``."""
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **self.arrays())
        return Path(path)

    @staticmethod
    def load_arrays(path: str | Path) -> dict[str, NDArray[np.float64]]:
        """Read arrays written by :meth:`save_arrays` (unknown names are refused)."""
        with np.load(path, allow_pickle=False) as npz:
            unknown = sorted(set(npz.files) - set(ARRAY_FIELDS))
            if unknown:
                raise ValueError(f"{path}: unknown arrays {unknown}; expected some of {', '.join(ARRAY_FIELDS)}")
            return {name: np.array(npz[name], dtype=float) for name in npz.files}

    @classmethod
    def from_saved(cls, scalars: dict[str, Any], arrays: dict[str, NDArray[np.float64]]) -> VerificationData:
        """Rebuild from :meth:`scalars` and the arrays read back from ``arrays.npz``."""
        return cls(**{**scalars, **arrays})
