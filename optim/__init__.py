"""CasADi verification of SMC-ILC gains: symbolic problem, checks, certificate.

``optim`` takes plain numpy arrays; it never imports fmpy, matplotlib or
``cosim``.
"""

from optim.certificate import Certificate, CertificateInputs, array_sha256, verify
from optim.checks import Check, ClosedFormGains, GainInterval, closed_form_gains
from optim.problem import PredictedRmsProblem, ProblemSolution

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
