"""CasADi verification of ILC gains: symbolic problem, falsifiable checks, answers, certificate.

``optim`` takes plain numpy arrays (:class:`VerificationData`); it never imports fmpy,
matplotlib, ``fmus`` or ``cosim`` beyond its bottom layer (``smcilc.cosim.io``: atomic writes, JSON).
"""

from smcilc.optim.answers import ANSWERS, DEFAULT_REQUIRED
from smcilc.optim.certificate import Certificate, Recheck, recheck, verify
from smcilc.optim.check import Check
from smcilc.optim.data import VerificationData, array_sha256
from smcilc.optim.gain_checks import WELL_POSED_MAX_COS2, ClosedFormGains, closed_form_gains, two_gain_conditioning
from smcilc.optim.problem import PredictedRmsProblem, ProblemSolution
from smcilc.optim.theorem_checks import GainInterval

__all__ = [
    "ANSWERS",
    "DEFAULT_REQUIRED",
    "WELL_POSED_MAX_COS2",
    "Certificate",
    "Check",
    "ClosedFormGains",
    "GainInterval",
    "PredictedRmsProblem",
    "ProblemSolution",
    "Recheck",
    "VerificationData",
    "array_sha256",
    "closed_form_gains",
    "recheck",
    "two_gain_conditioning",
    "verify",
]
