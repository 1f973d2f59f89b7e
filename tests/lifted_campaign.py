"""A campaign on the lifted model in numpy, for tests of the certificate without an FMU.

The plant is ``y_k = H_plant u_k + omega_k``; the law, observer and gain design are the
project's own (``smcilc.cosim.ilc``), run with ``H_model`` (the identified H, possibly wrong).
"""

from __future__ import annotations

import numpy as np

from smcilc.cosim.ilc.gains import design_gains, p_direction, smc_direction
from smcilc.cosim.ilc.laws import PIlc, SmcIlc
from smcilc.cosim.ilc.observer import DisturbanceObserver
from smcilc.cosim.verification import linear_from

# paper eq. (42): gantry robot X-axis
GANTRY_A = np.array([
    [2.41, -0.86, 0.85, -0.59, 0.30, -0.19, 0.32],
    [4.00, 0, 0, 0, 0, 0, 0],
    [0, 1.00, 0, 0, 0, 0, 0],
    [0, 0, 1.00, 0, 0, 0, 0],
    [0, 0, 0, 1.00, 0, 0, 0],
    [0, 0, 0, 0, 0.50, 0, 0],
    [0, 0, 0, 0, 0, 0.25, 0],
])
GANTRY_B = np.array([0.0313, 0, 0, 0, 0, 0, 0])
GANTRY_C = np.array([0.0095, -0.0023, 0.0048, -0.0027, 0.0029, -0.0011, 0.0029])


def toeplitz_lower(markov) -> np.ndarray:
    """Lower-triangular Toeplitz matrix of Markov parameters (by hand)."""
    m = np.asarray(markov, dtype=float)
    n = m.size
    H = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            H[i, j] = m[i - j]
    return H


def gantry_H(n: int = 11) -> np.ndarray:
    """Lifted H of the paper's gantry: Markov parameters C A^i Bu."""
    markov, x = [], GANTRY_B.copy()
    for _ in range(n):
        markov.append(float(GANTRY_C @ x))
        x = GANTRY_A @ x
    return toeplitz_lower(markov)


def gantry_reference(n: int = 11) -> np.ndarray:
    t = np.arange(1, n + 1, dtype=float)
    return 0.06 * np.sin(2.0 * t - np.pi / 3.0)


def simulate(H_plant, y_d, law: str = "smc", gamma: float | str = "auto", alpha: float = 0.5, trials: int = 30,
             H_model=None, K=None, z0=None, l: float | str = 0.0, omega=None):  # noqa: E741
    """Run a campaign; ``omega`` is ``(trials + 1, N)`` (default zeros). Returns a dict of arrays and gains."""
    Hp = np.asarray(H_plant, float)
    Hm = Hp if H_model is None else np.asarray(H_model, float)
    n = Hp.shape[0]
    om = np.zeros((trials + 1, n)) if omega is None else np.asarray(omega, float)
    e0 = y_d - (Hp @ np.zeros(n) + om[0])
    observer = None
    theta_hat0 = None
    if K is not None:
        Kv = np.broadcast_to(np.asarray(K, float), (n,)).copy()
        z0v = np.zeros(n) if z0 is None else np.broadcast_to(np.asarray(z0, float), (n,)).copy()
        observer = DisturbanceObserver(Hm, Kv, z0v)
        theta_hat0 = Kv * e0 - z0v
    direction = smc_direction(alpha) if law == "smc" else p_direction()
    design = None
    if gamma == "auto":
        design = design_gains(Hm, e0, direction, theta_hat0 if l == "auto" else None)
        gamma = design.gamma
        if l == "auto":
            l = design.l if design.l is not None else 0.0  # noqa: E741
    l = 0.0 if l == "auto" else l  # noqa: E741
    ilc = (SmcIlc(gamma, alpha, switching="lyapunov", observer=observer, l=l) if law == "smc"
           else PIlc(gamma, observer=observer, l=l))
    u = np.zeros(n)
    rec = {k: np.zeros((trials, n)) for k in ("e", "u", "theta", "theta_hat")}
    phases = []
    for k in range(trials):
        e = y_d - (Hp @ u + om[k])
        upd = ilc.update(e)
        rec["e"][k], rec["u"][k], rec["theta"][k] = e, u, om[k] - om[k + 1]
        if upd.theta_hat is not None:
            rec["theta_hat"][k] = upd.theta_hat
        phases.append(upd.phase)
        u = u + upd.du
    out = {**rec, "gamma": float(gamma), "l": float(l), "phases": np.array(phases), "design": design}
    out["linear_from"] = linear_from(out["phases"])
    if K is None:
        out["theta_hat"] = None
    out["K"], out["z0"] = (None, None) if K is None else (Kv, z0v)
    return out


def data_kwargs(sim, H, law="smc", alpha=0.5, design_law="smc", **extra) -> dict:
    """``optim.VerificationData`` keyword arguments for a simulated campaign."""
    kw = dict(H=H, e0=sim["e"][0], law=law, gamma=sim["gamma"], alpha=alpha if law != "p" else None,
              design_law=design_law, e=sim["e"], u=sim["u"], theta=sim["theta"], linear_from=sim["linear_from"],
              identification={"superposition_rel_error": 1e-15, "prediction_rel_error": 1e-15,
                              "repeatability_max_abs": 0.0, "amplitude": 1.0}, scenario="lifted")
    if law == "p" and design_law == "smc":
        kw["alpha"] = alpha
    if sim["K"] is not None:
        kw.update(K=sim["K"], z0=sim["z0"], l=sim["l"], theta_hat=sim["theta_hat"])
    kw.update(extra)
    return kw
