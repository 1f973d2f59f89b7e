"""CasADi verification of SMC-ILC gains: symbolic problem, checks, certificate.

``optim`` takes plain numpy arrays; it never imports fmpy, matplotlib or
``cosim``.
"""

from optim.certificate import Certificate, CertificateInputs, array_sha256, verify
from optim.check import Check
from optim.gain_checks import ClosedFormGains, closed_form_gains
from optim.problem import PredictedRmsProblem, ProblemSolution
from optim.theorem_checks import GainInterval

__all__ = [
    "Certificate",
    "CertificateInputs",
    "Check",
    "ClosedFormGains",
    "GainInterval",
    "PredictedRmsProblem",
    "ProblemSolution",
    "array_sha256",
    "closed_form_gains",
    "verify",
]
