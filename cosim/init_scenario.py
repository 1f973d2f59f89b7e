"""``smcilc init``: a commented, runnable starting scenario for a foreign FMU.

:func:`initial_scenario` checks the chosen variables against the model description, picks the
kind (co-simulation when declared, else model exchange), the sample time and horizon from the
default experiment, then runs two short probe trials on the FMU -- ``u = 0`` and a step of the
starting identification amplitude (the input's declared nominal, else its start, else 1:
:meth:`smcilc.cosim.ilc.amplitude.InputRange.initial`) -- so that the reference has a size the plant
reaches: a smooth rise ``y0 + A (1 - cos(pi (t - t0) / T)) / 2`` over the horizon T from the free response's first value
y0, with A half the step response's change over the horizon.  The law is ``kind = "auto"``: the simplest
law whose trial map is monotone and that learns on the identified model (P-type, else Q-filtered, else
norm-optimal: :mod:`smcilc.cosim.ilc.law_choice`); the number of trials is predicted: H is identified from
the FMU exactly as ``smcilc run`` does, the law chosen and designed by the same rule, and run on the lifted
model ``e_k = e_0 - H u_k`` until the RMS falls to :data:`TARGET` of its initial value (or 1.5 times the
floor a Q filter leaves, when higher), plus a margin; at most :data:`MAX_TRIALS`.  Everything the user should
look at is commented in the file.

With several inputs or outputs (``--input u1 --input u2 --output y1 --output y2``) the scenario lists them in
``plant.input`` / ``plant.output``, gives one reference per output (the same smooth rise, sized by that output's
response to a step of every input at once), and uses norm-optimal ILC on the whole block-lifted H (the
coupling between the channels is learnt, not left as a disturbance) with ``r_weight`` =
:data:`MIMO_R_FRACTION` x ||H||_2^2 (q = 1); the trials are predicted by running that law on the identified H.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.fmi.description import read_description
from smcilc.cosim.fmi.variables import resolve_io

DEFAULT_HORIZON = 50
MAX_HORIZON = 200
MAX_TRIALS = 1000
TARGET = 1e-6
MIMO_R_FRACTION = 1e-6
"""Several channels: the starting norm-optimal ``r_weight`` as a fraction of ``||H||_2^2`` (the largest gain of
the plant squared): on the model, an error direction whose gain is at least 1e-3 of the largest shrinks at least
by half per trial (the factor is r / (sigma^2 + r))."""


@dataclass(frozen=True)
class InitialScenario:
    """The scenario text and what it was derived from."""

    text: str
    kind: str
    step_size: float
    horizon: int
    reference: str
    notes: tuple[str, ...]


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _g(x: float) -> str:
    return f"{x:.6g}"


def initial_scenario(fmu: str | Path, input: str | Sequence[str], output: str | Sequence[str],
                     disturbance: str | None = None, out: str | Path = "scenario.toml", kind: str | None = None,
                     allow_local_output: bool = False) -> InitialScenario:
    """Write nothing; return the text of a starting scenario for ``fmu``.

    Parameters
    ----------
    fmu : path
        The FMU file.
    input, output : str or sequence of str
        Control input(s) and output(s); several of either make a scenario with several channels (module
        docstring).
    disturbance : str, optional
        Disturbance input name.
    out : path
        Where the scenario will be written (the FMU path in it is relative to this file's folder).
    kind : {"cs", "me"}, optional
        Force the FMU kind (default: co-simulation when the FMU declares it).

    Raises
    ------
    smcilc.cosim.errors.InputError
        For a wrong variable choice (naming the key and listing the valid choices) or an unusable FMU.
    """
    from smcilc.cosim.fmi.me import MePlant
    from smcilc.cosim.fmi.plant import FmuPlant

    fmu, out = Path(fmu).resolve(), Path(out).resolve()
    desc = read_description(fmu)
    inputs = (input,) if isinstance(input, str) else tuple(input)
    outputs = (output,) if isinstance(output, str) else tuple(output)
    for key, names in (("plant.input", inputs), ("plant.output", outputs)):
        if not names:
            raise InputError(f"key '{key}': no variable named")
        twice = [n for i, n in enumerate(names) if n in names[:i]]
        if twice:
            raise InputError(f"key '{key}': {twice[0]!r} is given twice; name each {key.split('.')[1]} once")
    for name in inputs:
        resolve_io(desc, name, "input", "plant.input")
    for name in outputs:
        resolve_io(desc, name, "output", "plant.output", allow_local=allow_local_output)
    if disturbance:
        resolve_io(desc, disturbance, "input", "plant.disturbance")
    if kind is None:
        kind = "cs" if "cs" in desc.kinds else "me"
    elif kind not in desc.kinds:
        raise InputError(f"{fmu}: --kind {kind}: the FMU declares {', '.join(desc.kinds)} only")
    notes = []
    de = desc.default_experiment
    step = de["step_size"]
    if not (step and 0 < step < math.inf):  # none declared, or nan, negative, infinite: not usable
        span = (de["stop_time"] or 0.0) - (de["start_time"] or 0.0)
        step = span / DEFAULT_HORIZON if span > 0 else 0.01
        notes.append(f"the FMU declares no DefaultExperiment stepSize: step_size = {_g(step)} was chosen here")
    horizon = DEFAULT_HORIZON
    if de["stop_time"] and step == de["step_size"]:
        horizon = int(round((de["stop_time"] - (de["start_time"] or 0.0)) / de["step_size"]))
        horizon = min(max(horizon, 10), MAX_HORIZON)
    t0 = float(de["start_time"] or 0.0)
    cls = FmuPlant if kind == "cs" else MePlant
    if len(inputs) > 1 or len(outputs) > 1:
        plant = cls(fmu, input=list(inputs), disturbance=disturbance or None, output=list(outputs), step_size=step,
                    allow_local_output=allow_local_output, start_time=t0, probe_amplitude="auto")
        with plant:
            return _initial_channels(plant, desc, fmu, out, kind, inputs, outputs, disturbance, allow_local_output,
                                     step, horizon, t0, notes)
    plant = cls(fmu, input=input, disturbance=disturbance or None, output=output, step_size=step,
                allow_local_output=allow_local_output, start_time=t0, probe_amplitude="auto")
    with plant:
        amplitude = plant.probe_amplitude
        free = plant.trial(np.zeros(horizon))
        stepped = plant.trial(np.full(horizon, amplitude))
        info = plant.info()
        change = float(stepped[-1] - free[-1])
        if change == 0.0 or not math.isfinite(change):
            peak = float(np.max(np.abs(stepped - free)))
            change = peak if peak > 0 else 1.0
            notes.append("the output's step response ends where it started: the reference size is a guess")
        size = 0.5 * change
        span = horizon * step
        offset = float(free[0])
        reference = _rise(size, offset, t0, span)
        text = _text(desc, fmu, out, kind, input, output, disturbance, allow_local_output, step, amplitude, info,
                     horizon, span, change, reference, notes, "{trials}")
        trials, why = _predict_trials(text, out, plant)
    notes.append(why)
    text = text.replace("{trials}", str(trials), 1).replace("{why}", f"# NOTE: {why}", 1)
    return InitialScenario(text=text, kind=kind, step_size=float(step), horizon=horizon, reference=reference,
                           notes=tuple(notes))


def _rise(size: float, offset: float, t0: float, span: float) -> str:
    """``offset + size (1 - cos(pi (t - t0) / T)) / 2``: a smooth rise over the horizon T."""
    t_expr = "t" if t0 == 0 else f"(t - {_g(t0)})"
    return (f"{_g(offset)} + " if offset else "") + f"{_g(size)} * (1 - cos(pi * {t_expr} / {_g(span)})) / 2"


def _initial_channels(plant, desc, fmu, out, kind, inputs, outputs, disturbance, allow_local_output, step, horizon,
                      t0, notes) -> InitialScenario:
    """The starting scenario of a plant with several channels (module docstring), ``plant`` open."""
    amplitudes = np.atleast_1d(np.asarray(plant.probe_amplitude, dtype=float))
    free = plant.trial(np.zeros((horizon, len(inputs)))).reshape(horizon, len(outputs))
    stepped = plant.trial(np.tile(amplitudes, (horizon, 1))).reshape(horizon, len(outputs))
    info = plant.info()
    span = horizon * step
    references = []
    for i, name in enumerate(outputs):
        change = float(stepped[-1, i] - free[-1, i])
        if change == 0.0 or not math.isfinite(change):
            peak = float(np.max(np.abs(stepped[:, i] - free[:, i])))
            change = peak if peak > 0 else 1.0
            notes.append(f"output {name}'s step response ends where it started: its reference size is a guess")
        references.append(_rise(0.5 * change, float(free[0, i]), t0, span))
    steps = ", ".join(f"{n} {_g(a)}" for n, a in zip(inputs, amplitudes, strict=True))
    text = _channels_text(desc, fmu, out, kind, inputs, outputs, disturbance, allow_local_output, step, info,
                          horizon, span, steps, references, notes)
    trials, r_weight, why = _predict_channels(text, out, plant)
    notes.append(why)
    text = text.replace("{notes}", "\n".join(f"# NOTE: {n}" for n in notes), 1)
    text = text.replace("{trials}", str(trials), 1).replace("{r_weight}", _g(r_weight), 1)
    return InitialScenario(text=text, kind=kind, step_size=float(step), horizon=horizon,
                           reference="; ".join(references), notes=tuple(notes))


def _predict_channels(text: str, out: Path, plant) -> tuple[int, float, str]:
    """Several channels: ``r_weight`` from the identified H, and the trials for norm-optimal ILC on it to reach
    TARGET x the initial RMS (the law itself iterated on the lifted model)."""
    from smcilc.cosim.campaign import identify_plant, reference
    from smcilc.cosim.ilc.filter_design import predict
    from smcilc.cosim.ilc.mimo_laws import NormOptimalMimoIlc
    from smcilc.cosim.mimo_design import operator_norm

    draft = text.replace("{notes}", "#", 1).replace("{trials}", "1", 1).replace("{r_weight}", "1", 1)
    scenario, path = _scenario_of(draft, out)
    try:
        ident = identify_plant(scenario, plant)
    except InputError as exc:
        raise InputError(str(exc).replace(path, str(out))) from None
    H = ident.H
    y_d, _ = reference(scenario, plant, ident.relative_degree)
    e = (y_d - ident.free_response).reshape(-1)
    norm = operator_norm(H)
    r_weight = MIMO_R_FRACTION * norm ** 2
    pred = predict(NormOptimalMimoIlc(H, 1.0, r_weight), H, e, MAX_TRIALS, TARGET)
    lin = "" if ident.linear else " (the plant is nonlinear: H is a local linearisation, so this is a guide)"
    law = f"norm-optimal ILC with r_weight = {r_weight:.4g} ({MIMO_R_FRACTION:g} x ||H||_2^2)"
    if pred.trials is not None:
        trials = min(MAX_TRIALS, int(math.ceil(1.2 * pred.trials)) + 5)
        return trials, r_weight, (f"trials = {trials}: on the lifted model {law} reaches {TARGET:g} of the initial "
                                  f"RMS after {pred.trials} trials, plus a margin{lin}")
    return MAX_TRIALS, r_weight, (f"trials = {MAX_TRIALS}: on the lifted model {law} does not reach {TARGET:g} of the "
                                  f"initial RMS within {MAX_TRIALS} trials (RMS ratio {pred.final_relative:.3g}); "
                                  f"lower r_weight{lin}")


def _scenario_of(text: str, out: Path):
    """The scenario of ``text`` as if written at ``out`` (read from a temporary file beside it), and that file."""
    from smcilc.cosim.scenario import load_scenario

    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=out.parent, suffix=".toml", delete=False) as fh:
        fh.write(text)
    try:
        return load_scenario(fh.name), fh.name
    finally:
        os.unlink(fh.name)


def _predict_trials(text: str, out: Path, plant) -> tuple[int, str]:
    """Trials for the law ``auto`` chooses to reach TARGET x the initial RMS on the identified lifted model."""
    from smcilc.cosim.campaign import identify_plant, reference
    from smcilc.cosim.ilc.filter_design import predict
    from smcilc.cosim.law_design import build_law, design

    scenario, path = _scenario_of(text.replace("{trials}", "1", 1).replace("{why}", "#", 1), out)
    try:
        ident = identify_plant(scenario, plant)
    except InputError as exc:  # name the scenario being written, not its temporary copy
        raise InputError(str(exc).replace(path, str(out))) from None
    y_d, _ = reference(scenario, plant, ident.relative_degree)
    e = y_d - ident.free_response
    gains = design(scenario, ident.H, e, None)
    law = build_law(scenario, ident.H, gains, None)
    floor = (gains.get("law_design") or {}).get("floor_relative") or 0.0
    target = max(TARGET, 1.5 * floor)
    pred = predict(law, ident.H, e, MAX_TRIALS, target)
    lin = "" if ident.linear else " (the plant is nonlinear: H is a local linearisation, so this is a guide)"
    chosen = f"law.kind = \"auto\" chose {law.name}: {gains['auto']['reason']}"
    if pred.trials is not None:
        trials = min(MAX_TRIALS, int(math.ceil(1.2 * pred.trials)) + 5)
        return trials, (f"trials = {trials}: on the lifted model the chosen law reaches {target:g} of the initial RMS "
                        f"after {pred.trials} trials, plus a margin{lin}. {chosen}")
    return MAX_TRIALS, (f"trials = {MAX_TRIALS}: on the lifted model the chosen law does not reach {target:g} of the "
                        f"initial RMS within {MAX_TRIALS} trials (RMS ratio {pred.final_relative:.3g}){lin}. {chosen}")


def _text(desc, fmu, out, kind, input, output, disturbance, allow_local_output, step, amplitude, info, horizon,
          span, change, reference, notes, trials) -> str:
    fmu_rel = os.path.relpath(fmu, out.parent)
    lines = [
        f"# Starting scenario for {fmu.name}, written by `smcilc init`; edit what you need (the reference first).",
        f"# FMU: {desc.model_name}, FMI {desc.fmi_version}, generated by {desc.generation_tool or '?'}",
        *[f"# NOTE: {n}" for n in notes],
        "{why}",
        f"name = {_toml_string(out.stem)}",
        f"description = {_toml_string('ILC on ' + desc.model_name + ' (from smcilc init)')}",
        f"trials = {trials}                    # K (predicted, see the note above)",
        f"horizon = {horizon}                     # N samples y(1..N) per trial ({_g(span)} time units)",
        "seed = 1",
        "",
        *_plant_lines(desc, fmu_rel, kind, f"input = {_toml_string(input)}", f"output = {_toml_string(output)}",
                      disturbance, allow_local_output, step, info, "impulses that identify H: auto (from the "
                      "input's nominal, range, start and the response) or a number"),
        "[reference]",
        "kind = \"expression\"                  # expression | csv",
        f"# a smooth rise of half the {_g(amplitude)}-step response's change ({_g(change)}) over the horizon",
        f"expression = {_toml_string(reference)}",
        "",
        "[disturbance]",
        "kind = \"none\"                        # none | csv (one column per trial) | paper_example1 | paper_example2",
        "",
        "[law]",
        "kind = \"auto\"                        # auto | p | qfilter | model_inverse | norm_optimal | smc | armstrong",
        "# auto: the simplest law whose trial map is monotone and that learns on the identified model (P-type,",
        "# else Q-filtered, else norm-optimal; the NOTE above says which and why); or give a law and its keys,",
        "# e.g. kind = \"p\" with gamma = \"auto\" (P-ILC's own predicted-RMS optimum, Theorem 3)",
        "",
        "# [observer]                         # a disturbance observer (Theorem 3's second gain l)",
        "# gains = 0.2",
        "# z0 = \"zero\"",
        "# l = \"auto\"",
    ]
    return "\n".join(lines) + "\n"


def _plant_lines(desc, fmu_rel, kind, input_line, output_line, disturbance, allow_local_output, step, info,
                 amplitude_note) -> list[str]:
    """The ``[plant]`` table of a starting scenario, with its comments (ending in a blank line)."""
    return [
        "[plant]",
        f"fmu = {_toml_string(fmu_rel)}",
        f"kind = \"{kind}\"                          # cs | me (the FMU declares: {', '.join(desc.kinds)})",
        input_line,
        f"disturbance = {_toml_string(disturbance or '')}" + ("" if disturbance else "          # \"\" = none"),
        output_line,
        *(["allow_local_output = true"] if allow_local_output else []),
        f"step_size = {step!r}"
        + ("" if desc.default_experiment["step_size"] else "            # chosen here: the FMU declares none"),
        f"identification_amplitude = \"auto\"     # {amplitude_note}",
        "# start_values = { }                     # parameters before initialisation; arrays as nested lists",
        *([f"# solver = \"{info.solver}\"; tolerance = {info.tolerance!r}   (model exchange integration)"]
          if kind == "me" else []),
        f"# restart by {info.restart_method}: {info.restart_reason}",
        "",
    ]


def _toml_list(names: Sequence[str]) -> str:
    return "[" + ", ".join(_toml_string(n) for n in names) + "]"


def _channels_text(desc, fmu, out, kind, inputs, outputs, disturbance, allow_local_output, step, info, horizon, span,
                   steps, references, notes) -> str:
    """The scenario text of a plant with several channels; ``{notes}``, ``{trials}`` and ``{r_weight}`` are filled
    in once the trials are predicted."""
    fmu_rel = os.path.relpath(fmu, out.parent)
    lines = [
        f"# Starting scenario for {fmu.name}, written by `smcilc init`; edit what you need (the references first).",
        f"# FMU: {desc.model_name}, FMI {desc.fmi_version}, generated by {desc.generation_tool or '?'}",
        "{notes}",
        f"name = {_toml_string(out.stem)}",
        f"description = {_toml_string('Norm-optimal ILC on ' + desc.model_name + ' (from smcilc init)')}",
        "trials = {trials}                    # K (predicted, see the note above)",
        f"horizon = {horizon}                     # N samples y(1..N) per trial ({_g(span)} time units)",
        "seed = 1",
        "",
        *_plant_lines(desc, fmu_rel, kind, f"input = {_toml_list(inputs)}          # {len(inputs)} control inputs (m)",
                      f"output = {_toml_list(outputs)}          # {len(outputs)} outputs (p), one reference each",
                      disturbance, allow_local_output, step, info, "one impulse per input identifies the "
                      "block-lifted H: auto (from each input's nominal, range, start and the response) or a number"),
        "[reference]",
        "kind = \"expression\"                  # expression | csv (column = one name per output) | result",
        f"# per output, a smooth rise of half its response's change to a step of every input ({steps})",
        "expression = [",
        *[f"    {_toml_string(r)},   # {name}" for r, name in zip(references, outputs, strict=True)],
        "]",
        "",
        "[disturbance]",
        "kind = \"none\"                        # none | csv (one column per trial) | paper_example1 | paper_example2",
        "",
        "[law]",
        "kind = \"norm_optimal\"                # norm_optimal | p (the SMC-ILC and Armstrong laws are SISO)",
        "q_weight = 1.0                       # a number, a list (the diagonal, one per output) or a p x p matrix",
        f"r_weight = {{r_weight}}                 # the same, one per input; here {MIMO_R_FRACTION:g} x ||H||_2^2",
        "coupling = \"full\"                    # full: learn on the whole H | diagonal: a learner per channel i -> i",
        "# kind = \"p\"; gamma = \"auto\"        # P-type: auto (beta pinv(G_d)), a number or an m x p gain matrix",
    ]
    return "\n".join(lines) + "\n"
