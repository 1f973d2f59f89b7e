"""Identify the block-lifted model of a plant with several channels (m inputs, p outputs), per channel pair.

The trials and checks of :mod:`smcilc.cosim.ilc.identify`, made per input and judged per channel pair (input j
-> output i) against each output's own noise floor (:class:`~smcilc.cosim.ilc.noise.NoiseFloor`: outputs in
different units have different floors):

- **relative degree**: a start-of-step probe (free response twice, then one impulse per input at t = 0, grown
  tenfold while ``identification_amplitude = "auto"`` and no output stands out of its floor) gives ``d_ij``, the
  first Markov parameter of the pair above its threshold ``SAFETY * 2 eps_i / a_j``.  The lifted vectors are
  aligned on the smallest, ``d = min d_ij`` (every output read at y(d .. N-1+d)), so the first Markov block
  ``G_d`` is the diagonal block of H; a pair with a larger ``d_ij`` has zeros there.  An output no input moves,
  or an input that moves no output, is refused.
- **Markov blocks**: in that alignment the free response ``omega`` (N, p), then an impulse on each input at
  sample 0 (m trials) gives column j of every block, ``G_k[:, j] = (y(a_j e_0) - omega)(k) / a_j``;
- **time invariance and causality** per pair: an impulse on each input at ``N // 2`` must give the same column
  delayed (m trials);
- **linearity and the floor** per output: two random inputs on every channel at once, their sum and a repeat,
  and the same three at a tenth of the amplitudes (the superposition residual, the repeatability and the
  rounding of each output, :mod:`smcilc.cosim.ilc.noise`); the prediction ``H u + omega`` of a random input.

A plant that passes every pair and output gets a :class:`~smcilc.cosim.ilc.lifted.BlockToeplitzOperator` from
``3 + 3 m + 7`` trials (``2 + m`` of them the probe); any other plant a dense (N p) x (N m) H from one impulse
per sample and input (``N m`` trials), refused above the dense-memory ceiling.  Reads that perturb (start- vs
end-of-step) are compared for every input's impulse, and the stepping self-check (plain fmpy stepping of a fresh
instance) runs on input 1's impulse, as for a SISO plant.

The automatic amplitude grows but is not shrunk for nonlinearity here (a nonlinear plant with several channels
is held as a dense local linearisation at the amplitude found).
"""

from __future__ import annotations

import math

import numpy as np

from smcilc.cosim.ilc.amplitude import AUTO, MAX_GROWTH, InputRange
from smcilc.cosim.ilc.identify import STRUCTURES, Identification
from smcilc.cosim.ilc.lifted import (
    BlockToeplitzOperator,
    DenseOperator,
    LiftedOperator,
    check_dense_memory,
)
from smcilc.cosim.ilc.noise import (
    NOISE_FRACTION,
    SECOND_AMPLITUDE_RATIO,
    NoiseFloor,
    OutputRange,
    rounding,
    solver_error,
    superposition_noise,
)
from smcilc.cosim.ilc.probes import (
    SAFETY,
    AlignedPlant,
    NoResponseError,
    TrialPlant,
    largest_abs,
    relative_bound,
    relative_error,
)

__all__ = ["identify_channels"]


class _Session:
    """The trials of one identification with several outputs: labels, each output's range and repeats."""

    def __init__(self, plant: TrialPlant, n: int, m: int, tolerance: float | None, total: int) -> None:
        self.plant, self.n, self.m, self.tolerance = plant, n, m, tolerance
        self.done, self.total = 0, total
        self.outputs: list[OutputRange] = []
        self.pairs: list[np.ndarray] = []  # per repeat: the largest difference of each output

    def _label(self) -> str:
        self.done += 1
        self.total = max(self.total, self.done)
        return f"identification trial {self.done} of {self.total}"

    def plan(self, more: int) -> None:
        self.total = max(self.total, self.done) + more

    def _observe(self, y: np.ndarray) -> np.ndarray:
        if not self.outputs:
            self.outputs = [OutputRange() for _ in range(y.shape[1])]
        for i, rng in enumerate(self.outputs):
            rng.observe(y[:, i])
        return y

    def run(self, u: np.ndarray, sample: str = "end") -> np.ndarray:
        return self._observe(self.plant.trial(u, np.zeros(u.shape[0]), k=self._label(), sample=sample))

    def aligned(self, aligned: AlignedPlant, u: np.ndarray) -> np.ndarray:
        return self._observe(aligned.raw_trial(u, np.zeros(aligned.run_length(u.shape[0])), k=self._label()))

    def repeat(self, a: np.ndarray, b: np.ndarray) -> None:
        self.pairs.append(np.max(np.abs(a - b), axis=0, initial=0.0))

    def floors(self, response: np.ndarray, superposition: list[tuple[float, str]] | None = None) -> list[NoiseFloor]:
        """Each output's floor (``response``: each output's largest response, for the solver term)."""
        out = []
        for i, rng in enumerate(self.outputs):
            sup = superposition[i] if superposition else (0.0, "")
            out.append(NoiseFloor(repeatability=max((float(p[i]) for p in self.pairs), default=0.0),
                                  superposition=sup[0], rounding=rounding(rng.variation, rng.peak),
                                  solver=solver_error(self.tolerance, float(response[i])), repeats=len(self.pairs),
                                  variation=rng.variation, peak=rng.peak, note=sup[1]))
        return out


def _names(ranges: tuple[InputRange, ...], outputs: tuple[str, ...] | None, p: int) -> tuple[list[str], list[str]]:
    return [r.name for r in ranges], list(outputs) if outputs else [f"y{i + 1}" for i in range(p)]


def identify_channels(plant: TrialPlant, n_samples: int, input_ranges: tuple[InputRange, ...],
                      amplitude: float | str = AUTO, seed: int = 0, structure: str = "auto",
                      tolerance: float | None = None, output_names: tuple[str, ...] | None = None) -> Identification:
    """Identify the relative degree, the block-lifted H and the free response of a plant with several channels.

    Parameters
    ----------
    plant : TrialPlant
        A plant whose trials map ``u`` of shape (N, m) to ``y`` of shape (N, p).
    n_samples : int
        Trial length N.
    input_ranges : tuple of InputRange
        Each control input's declared scale (its ``name`` names it in messages and records): m of them.
    amplitude : float or "auto"
        The impulse on every input, or ``"auto"``: each input's from its declared scale, grown (module docstring).
    seed, structure, tolerance
        As for :func:`smcilc.cosim.ilc.identify.identify`.
    output_names : tuple of str, optional
        The outputs' names, for messages and records.

    Returns
    -------
    Identification
        With ``channels`` holding what was found per channel pair and per output; the scalar checks are those of
        the worst pair or output (largest error relative to its threshold).

    Raises
    ------
    NoResponseError
        If an output responds to no input, or an input moves no output, within ``N + 1`` samples.
    InputError
        If a dense H is needed and exceeds the dense-memory ceiling.
    """
    if structure not in STRUCTURES:
        raise ValueError(f"lifted model structure must be one of {', '.join(STRUCTURES)}, got {structure!r}")
    n, m = n_samples, len(input_ranges)
    auto = amplitude == AUTO
    if not auto and not float(amplitude) > 0:
        raise ValueError(f"identification amplitude must be > 0 or {AUTO!r}, got {amplitude!r}")
    shift = n // 2
    s = _Session(plant, n, m, tolerance, 2 + m + 1 + (2 if shift else 1) * m + 7)
    amps = np.array([r.initial()[0] if auto else float(amplitude) for r in input_ranges])
    how = [f"auto: started at {r.initial()[1]}" if auto else f"explicit: identification_amplitude = {amplitude:g}"
           for r in input_ranges]

    # -- relative degree: start-of-step probe ---------------------------------------------------------------
    zeros = np.zeros((n + 1, m))
    free = s.run(zeros, "start")
    s.repeat(free, s.run(zeros, "start"))
    p = free.shape[1]
    inputs, outputs = _names(input_ranges, output_names, p)
    probe = np.empty((n + 1, p, m))
    probe_y = []
    for j in range(m):
        tried = []
        while True:
            u = zeros.copy()
            u[0, j] = amps[j]
            y = s.run(u, "start")
            floors = s.floors(np.max(np.abs(y - free), axis=0))
            standing = max(largest_abs(y[:, i] - free[:, i]) / f.value if f.value > 0 else math.inf
                           for i, f in enumerate(floors))
            tried.append((amps[j], standing, y))
            if len(tried) >= 2 and standing < 2.0 * tried[-2][1]:  # the floor grows with the response
                amps[j], _, y = tried[-2]
                break
            bigger = input_ranges[j].grown(amps[j])
            if not auto or standing * NOISE_FRACTION >= 1.0 or len(tried) > MAX_GROWTH or bigger is None:
                break
            s.plan(1)
            amps[j] = bigger
        if auto and len(tried) > 1:
            how[j] += f", grown to {amps[j]:g}"
        probe[:, :, j] = (y - free) / amps[j]
        probe_y.append(y)
    floors = s.floors(np.max(np.abs(probe * amps), axis=(0, 2)))
    eps = np.array([f.value for f in floors])
    threshold = SAFETY * 2.0 * eps[:, None] / amps[None, :]  # (p, m)
    degrees = np.full((p, m), -1)
    for i in range(p):
        for j in range(m):
            hits = np.flatnonzero(np.abs(probe[:, i, j]) > threshold[i, j])
            degrees[i, j] = hits[0] if hits.size else -1
    for i in range(p):
        if np.all(degrees[i] < 0):
            raise NoResponseError(
                f"output {outputs[i]!r} responds to none of the inputs {', '.join(inputs)} within y(0..{n}) (impulses "
                f"of {', '.join(f'{a:g}' for a in amps)} at t = 0; its noise floor {floors[i].describe()}); next: "
                "another output, larger identification amplitudes or a longer horizon")
    for j in range(m):
        if np.all(degrees[:, j] < 0):
            raise NoResponseError(
                f"input {inputs[j]!r} moves none of the outputs {', '.join(outputs)} within y(0..{n}) (an impulse of "
                f"{amps[j]:g} at t = 0); next: another input, a larger identification amplitude or a longer horizon")
    d = int(degrees[degrees >= 0].min())

    # -- the block at the amplitudes: free response, impulses, shifted impulses, superposition ------------------
    aligned = AlignedPlant(plant, d)
    lag = aligned.lag
    omega_raw = s.aligned(aligned, np.zeros((n, m)))
    omega = omega_raw[lag:]
    G = np.empty((n, p, m))
    shifted = np.empty((n, p, m))
    impulse_raw = []
    for j in range(m):
        u = np.zeros((n, m))
        u[0, j] = amps[j]
        raw = s.aligned(aligned, u)
        impulse_raw.append(raw)
        G[:, :, j] = (raw[lag:] - omega) / amps[j]
    for j in range(m):
        if shift:
            u = np.zeros((n, m))
            u[shift, j] = amps[j]
            shifted[:, :, j] = (s.aligned(aligned, u)[lag:] - omega) / amps[j]
        else:
            shifted[:, :, j] = G[:, :, j]
    draws = np.random.default_rng(seed).standard_normal((2, n, m))
    u1, u2 = amps * draws[0], amps * draws[1]
    y1 = s.aligned(aligned, u1)[lag:]
    s.repeat(y1, s.aligned(aligned, u1)[lag:])
    y2 = s.aligned(aligned, u2)[lag:]
    y12 = s.aligned(aligned, u1 + u2)[lag:]
    b = amps / SECOND_AMPLITUDE_RATIO
    y1b, y2b, y12b = (s.aligned(aligned, b * v)[lag:] for v in (draws[0], draws[1], draws[0] + draws[1]))
    residual, residual_low = y12 - y1 - y2 + omega, y12b - y1b - y2b + omega
    response = np.max(np.abs(np.concatenate([G * amps, shifted * amps], axis=0)), axis=(0, 2))
    response = np.maximum(response, np.max(np.abs(np.stack([y1, y2, y12]) - omega), axis=(0, 1)))
    floors = s.floors(response, [superposition_noise(residual_low[:, i], y12b[:, i] - omega[:, i],
                                                     SECOND_AMPLITUDE_RATIO) for i in range(p)])
    eps = np.array([f.value for f in floors])

    per_output = []
    for i in range(p):
        f = floors[i]
        error = relative_error(residual[:, i], y12[:, i] - omega[:, i])
        others = max(f.repeatability, f.rounding, f.solver)
        sup_threshold = relative_bound(4.0 * others, y12[:, i] - omega[:, i])
        if f.superposition > 0.0:
            sup_threshold = max(sup_threshold, SAFETY * SECOND_AMPLITUDE_RATIO
                                * relative_error(residual_low[:, i], y12[:, i] - omega[:, i]))
        per_output.append({
            "output": outputs[i], "noise_floor": f.value, "noise": {**f.to_dict(), "described": f.describe()},
            "superposition_rel_error": error,
            "superposition_rel_error_low_amplitude": relative_error(residual_low[:, i], y12b[:, i] - omega[:, i]),
            "superposition_threshold": sup_threshold, "linear": bool(error <= sup_threshold)})
    pairs = []
    for i in range(p):
        for j in range(m):
            h_max = largest_abs(np.concatenate([G[:, i, j], shifted[:, i, j]])) or 1.0
            causality = largest_abs(shifted[:shift, i, j]) / h_max
            toeplitz = largest_abs(shifted[shift:, i, j] - G[: n - shift, i, j]) / h_max
            c_thr, t_thr = (SAFETY * c * eps[i] / (amps[j] * h_max) for c in (2.0, 4.0))
            dij = int(degrees[i, j])
            pairs.append({
                "input": inputs[j], "output": outputs[i], "relative_degree": None if dij < 0 else dij,
                "first_markov": None if dij < 0 else float(probe[dij, i, j]),
                "markov_threshold": float(threshold[i, j]),
                "causality_rel_error": causality, "causality_threshold": c_thr, "toeplitz_rel_error": toeplitz,
                "toeplitz_threshold": t_thr, "time_invariant": bool(causality <= c_thr and toeplitz <= t_thr)})
    linear = all(o["linear"] for o in per_output)
    time_invariant = all(q["time_invariant"] for q in pairs)
    lti = linear and time_invariant

    if structure == "toeplitz" or (structure == "auto" and lti):
        H: LiftedOperator = BlockToeplitzOperator(G)
        reason = ("linear and time invariant on every channel pair: Markov blocks from one impulse per input" if lti
                  else "lifted_model = 'toeplitz' (forced): the first impulse responses as an LTI approximation")
    else:
        worst = [o["output"] for o in per_output if not o["linear"]]
        varying = [f"{q['input']} -> {q['output']}" for q in pairs if not q["time_invariant"]]
        reason = ("lifted_model = 'dense'" if structure == "dense" else
                  ("linearity test failed on " + ", ".join(worst) if worst else
                   "time-invariance test failed on " + ", ".join(varying)) + ": every column from an impulse")
        check_dense_memory(n, reason.split(":")[0] + ", so H", outputs=p, inputs=m,
                           remedy="set [plant] lifted_model = \"toeplitz\" to use the impulse responses as an LTI "
                                  "approximation")
        s.plan(max(n - 1 - (1 if shift else 0), 0) * m)
        dense = np.empty((n, p, n, m))
        for j in range(m):
            dense[:, :, 0, j] = G[:, :, j]
            dense[:, :, shift, j] = shifted[:, :, j]
        for t in range(1, n):
            if t == shift:
                continue
            for j in range(m):
                u = np.zeros((n, m))
                u[t, j] = amps[j]
                dense[:, :, t, j] = (s.aligned(aligned, u)[lag:] - omega) / amps[j]
        H = DenseOperator(dense.reshape(n * p, n * m), copy=False, inputs=m, outputs=p)

    # -- reads that perturb, stepping self-check ------------------------------------------------------------
    reads = _compare_reads(free, probe_y, impulse_raw, omega_raw, probe, amps, eps, d)
    stepping = _stepping_check(plant, impulse_raw[0], amps[0], m, eps, d)
    prediction = relative_error((y1 - (H @ u1.ravel()).reshape(n, p) - omega).ravel(), (y1 - omega).ravel())
    prediction_threshold = relative_bound(2.0 * float(eps.max()) * (1.0 + float(np.max(
        np.sum(np.abs(u1), axis=0) / amps))), (y1 - omega).ravel())

    def worst(records, error, limit):
        return max(records, key=lambda r: r[error] / r[limit] if r[limit] > 0 else math.inf)

    sup_worst, caus_worst, toep_worst = (worst(per_output, "superposition_rel_error", "superposition_threshold"),
                                         worst(pairs, "causality_rel_error", "causality_threshold"),
                                         worst(pairs, "toeplitz_rel_error", "toeplitz_threshold"))
    floor_worst = max(floors, key=lambda f: f.value)
    channels = {
        "inputs": inputs, "outputs": outputs, "amplitudes": [float(a) for a in amps],
        "amplitude_sources": how, "relative_degrees": degrees.tolist(),
        "first_markov_block": G[0].tolist(), "pairs": pairs, "per_output": per_output, "linear": linear,
        "time_invariant": time_invariant,
        "alignment_note": ("every output read at y(d .. N-1+d) with d the smallest relative degree of the pairs; "
                           "a pair of larger relative degree has zeros in the first Markov block"),
    }
    return Identification(
        H=H, free_response=omega, amplitude=tuple(float(a) for a in amps), h0=float(largest_abs(G[0])),
        repeatability=max(f.repeatability for f in floors), superposition_error=sup_worst["superposition_rel_error"],
        prediction_error=prediction, causality_error=caus_worst["causality_rel_error"],
        toeplitz_error=toep_worst["toeplitz_rel_error"], trials=s.done, structure_reason=reason, shift=shift,
        relative_degree=d, noise_floor=float(eps.max()), solver_tolerance=tolerance,
        superposition_threshold=sup_worst["superposition_threshold"], prediction_threshold=prediction_threshold,
        causality_threshold=caus_worst["causality_threshold"], toeplitz_threshold=toep_worst["toeplitz_threshold"],
        markov_below_degree=float(largest_abs(probe[:d])) if d else 0.0, markov_threshold=float(threshold.max()),
        amplitude_source="; ".join(f"{name}: {text}" for name, text in zip(inputs, how, strict=True)),
        amplitudes_tried=tuple(float(a) for a in amps), superposition_error_low=float(max(
            o["superposition_rel_error_low_amplitude"] for o in per_output)),
        noise={**floor_worst.to_dict(), "described": floor_worst.describe()}, reads=reads, stepping_check=stepping,
        channels=channels,
    )


def _compare_reads(free: np.ndarray, probe_y: list[np.ndarray], impulse_raw: list[np.ndarray],
                   omega_raw: np.ndarray, probe: np.ndarray, amps: np.ndarray, eps: np.ndarray, d: int) -> dict:
    """Start-of-step probe trials against the same impulses read at the end of each step (every input)."""
    if d == 0:
        return {"perturb": None, "max_abs_difference": None, "allowance": None,
                "note": "relative degree 0: every trial reads at the start of each step"}
    n = free.shape[0] - 1
    diff = largest_abs(free[1:] - omega_raw[:n])
    for j, (start, end) in enumerate(zip(probe_y, impulse_raw, strict=True)):
        expected = end[:n].copy()
        expected[0] -= probe[0, :, j] * amps[j]  # y(1) at the end of step 0 still holds D u(0)
        diff = max(diff, largest_abs(start[1:] - expected))
    allowance = SAFETY * 4.0 * float(eps.max())
    perturb = bool(diff > allowance)
    return {"perturb": perturb, "max_abs_difference": diff, "allowance": allowance,
            "note": ("reading y after setting the inputs and before the step changes this FMU's trajectory; the Markov "
                     "blocks come from end-of-step trials" if perturb else "start-of-step and end-of-step reads agree")}


def _stepping_check(plant: TrialPlant, impulse_raw: np.ndarray, a: float, m: int, eps: np.ndarray, d: int) -> dict:
    """Input 1's end-of-step impulse trial against plain fmpy stepping of a fresh instance."""
    plain = getattr(plant, "plain_trial", None)
    if plain is None or d == 0:
        return {"status": "not run", "note": "the plant offers no independent stepping (not an FMU co-simulation)"
                if plain is None else "relative degree 0: the identification reads at the start of each step"}
    u = np.zeros((impulse_raw.shape[0], m))
    u[0, 0] = a
    reference = plain(u, np.zeros(u.shape[0]))
    if isinstance(reference, str):
        return {"status": "not run", "note": reference}
    diff, allowance = largest_abs(np.asarray(reference) - impulse_raw), SAFETY * 2.0 * float(eps.max())
    ok = diff <= allowance
    return {"status": "agrees" if ok else "differs", "max_abs_difference": diff, "allowance": allowance,
            "note": ("the same impulse trial on input 1, read at the end of each step, on a fresh instance stepped "
                     "with default arguments" if ok else "check the restart and rollback notes of the plant, or "
                                                          "report the FMU")}
