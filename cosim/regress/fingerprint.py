"""The plant fingerprint of a case: what the identified lifted model says about the plant's response.

Learning compensates a changed plant: a 1 % actuator change leaves the RMS curves of a converging campaign
unchanged and moves the learned input by less than 1 %.  The fingerprint compares the plant itself, as the
campaign identified it before trial 0:

- a **Toeplitz** H (linear, time-invariant plant): its Markov parameters ``h_0 .. h_(N-1)`` (the first column);
- a **block-Toeplitz** H (linear, time-invariant plant with several inputs or outputs): its Markov blocks
  ``h_t[i, j]`` (output i, input j), stored flat in the order t, i, j;
- a **dense** H (nonlinear or time-varying plant): the 2-norm of each column, and the matrix's Frobenius,
  spectral, 1- and infinity-norms (H itself, N^2 numbers, is not stored).

Both also record the structure, the relative degree, N, the sha256 of H's float64 bytes (bit-identical or
not, information only) and the noise threshold of the identification (``markov_threshold``: the largest
``|h_i|`` the plant's measured noise floor explains).

:func:`plant_deviation` (the ``plant response`` comparison) fails when the values leave a tight tube around the
baseline's:
``max_i |v_i - v_i^b| <= max(plant_rtol * max_i |v_i^b|, noise)``, the noise being the larger threshold of
the two identifications (times sqrt(N) for column norms), so an FMU with a variable-step solver does not fail
on its own tolerance while a deterministic FMU is held to ``plant_rtol`` (default 1e-6; round-off across
machines is ~1e-13).
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

__all__ = ["FINGERPRINT_KINDS", "plant_deviation", "plant_fingerprint"]

#: What the values of a fingerprint are, by H's structure, and the CSV header they are stored under.
FINGERPRINT_KINDS = {"toeplitz": ("index", "markov"), "block_toeplitz": ("index", "markov"),
                     "dense": ("column", "norm")}
_NORMS = ("fro", "two", "one", "inf")


def plant_fingerprint(identification) -> tuple[dict, np.ndarray]:
    """The fingerprint of an identification: ``(record, values)``.

    Parameters
    ----------
    identification : smcilc.cosim.ilc.identify.Identification

    Returns
    -------
    record : dict
        ``structure``, ``relative_degree``, ``N``, ``values`` (what they are: ``markov`` or ``column_norms``),
        ``noise`` (the identification's ``markov_threshold``), ``sha256`` of H, and ``norms`` for a dense H.
    values : ndarray
        Markov parameters (Toeplitz, shape (N,)), Markov blocks flat (block-Toeplitz, shape (N p m,)) or column
        2-norms (dense).
    """
    H = identification.H
    record = {"structure": identification.structure, "relative_degree": int(identification.relative_degree),
              "N": int(H.n), "noise": float(identification.markov_threshold)}
    if identification.structure == "toeplitz":
        values = np.asarray(H.first_column(), dtype=float).copy()
        record.update(values="markov", sha256=hashlib.sha256(np.ascontiguousarray(values).tobytes()).hexdigest())
        return record, values
    if identification.structure == "block_toeplitz":
        blocks = np.ascontiguousarray(H.markov, dtype=float)
        values = blocks.ravel().copy()
        record.update(values="markov_blocks", channels=[int(blocks.shape[1]), int(blocks.shape[2])],
                      sha256=hashlib.sha256(values.tobytes()).hexdigest())
        return record, values
    dense = np.ascontiguousarray(H.toarray(), dtype=float)
    values = np.linalg.norm(dense, axis=0)
    norms = {"fro": float(np.linalg.norm(dense, "fro")), "two": float(np.linalg.norm(dense, 2)),
             "one": float(np.linalg.norm(dense, 1)), "inf": float(np.linalg.norm(dense, np.inf))}
    record.update(values="column_norms", sha256=hashlib.sha256(dense.tobytes()).hexdigest(), norms=norms)
    return record, values


def plant_deviation(current: dict | None, current_values: np.ndarray, baseline: dict | None,
                    baseline_values: np.ndarray, plant_rtol: float) -> tuple[bool, str, float | None]:
    """The fingerprint of this run against the baseline's (see the module docstring).

    ``current`` / ``baseline`` are the fingerprint records (None: no fingerprint), ``*_values`` their values.

    Returns
    -------
    tuple
        ``(passed, one-line detail, share)``: share is the deviation over the allowed one (None when the
        fingerprints cannot be compared).
    """
    if baseline is None:
        return (False, "the baseline has no plant fingerprint (made before baseline format 2): rewrite it with "
                     "--update-baseline", None)
    if current is None:
        return False, "this run has no plant fingerprint", None
    changed = [f"{key} {baseline.get(key)} -> {current.get(key)}"
               for key in ("structure", "relative_degree", "N", "channels") if current.get(key) != baseline.get(key)]
    if changed:
        return False, "plant response changed: " + "; ".join(changed), math.inf
    cur, base = np.asarray(current_values, dtype=float), np.asarray(baseline_values, dtype=float)
    if cur.shape != base.shape:
        return False, f"plant response changed: {cur.size} values, baseline {base.size}", math.inf
    scale = float(np.max(np.abs(base))) if base.size else 0.0
    noise = max(float(current.get("noise") or 0.0), float(baseline.get("noise") or 0.0))
    if current["structure"] == "dense":
        noise *= math.sqrt(max(cur.size, 1))
    allowed = max(plant_rtol * scale, noise, 1e-300)
    diff = np.abs(cur - base)
    finite = bool(np.all(np.isfinite(cur) == np.isfinite(base)))
    diff = np.where(np.isnan(diff), np.inf, diff)
    worst_i = int(np.argmax(diff)) if diff.size else 0
    worst = float(diff[worst_i]) if diff.size else 0.0
    what = "column norm" if current["structure"] == "dense" else "h"
    norm_note = ""
    if current["structure"] == "dense":
        for name in _NORMS:
            c, b = (current.get("norms") or {}).get(name), (baseline.get("norms") or {}).get(name)
            if c is None or b is None:
                continue
            rel = abs(c - b) / max(abs(b), 1e-300)
            if rel * scale > worst:  # a norm that moved more than any column, in the same units
                worst, norm_note = rel * scale, f"; ||H||_{name} {c:.8g} vs baseline {b:.8g}"
    unit = scale if scale > 0 else 1.0
    share = worst / allowed
    index = f"{worst_i}"
    if current["structure"] == "block_toeplitz" and current.get("channels"):
        p, m = current["channels"]
        t, i, j = np.unravel_index(worst_i, (cur.size // (p * m), p, m))
        index = f"{t}][{i},{j}"  # h[t][output, input]
    where = f"{what}[{index}] {cur[worst_i]:.8g} vs baseline {base[worst_i]:.8g}" if diff.size else "no values"
    relative = f"{worst / unit:.3g} of max |{what}|"
    if not finite or not share <= 1.0:
        return False, f"plant response changed by {relative} (allowed {allowed / unit:.3g}): {where}{norm_note}", share
    same = " (H bit-identical)" if current.get("sha256") == baseline.get("sha256") else ""
    return True, f"plant response unchanged: worst {relative} (allowed {allowed / unit:.3g}){same}", share
