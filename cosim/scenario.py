"""Scenarios: one TOML file describes one ILC campaign, validated on load.

Format (every key: docs/scenario-keys.md, generated from :data:`SCENARIO_KEYS`; docs/scenarios.md)::

    name = "gantry_nominal_smc"        # optional, defaults to the file stem
    description = "..."
    trials = 500                        # number of trials K
    horizon = 11                        # trial length N (samples y(1..N))
    seed = 1                            # seeds every random draw of the campaign

    [plant]
    bundled = "gantry_x"                # a bundled plant ...
    fmi = 2                             # ... built for FMI 2 or 3
    # fmu = "my_plant.fmu"              # ... or a user FMU (path relative to this file)
    # input = "u"; disturbance = "tau"; output = "y"; step_size = 0.01
    #   (disturbance: default "tau" for bundled plants, none for a user FMU; "" = none;
    #    FMI 3 array elements as "u[1]", 1-based, row-major)
    # allow_local_output = false        # true: the output may be a local variable
    # start_values = { "x0[1]" = 60.0 } # start values of any type; arrays as nested lists
    # kind = "auto"                     # auto (co-simulation when the FMU has it) | cs | me
    # solver = "cvode"; tolerance = 1e-8; max_step = 0.01   (model exchange integration)
    # restart = "snapshot"              # force snapshot | reset | reinstantiate (default: best, checked)
    # identification_amplitude = "auto"  # or a number: impulse size (auto: from the input's nominal/min/max/start)
    # lifted_model = "auto"             # auto | toeplitz | dense (how H is identified and held)
    # parameters = "set.ssv"            # an SSP parameter set: its values become start values; or "system.ssp":
    #                                   #   the plant FMU and its parameter bindings from an SSP package
    # component = "plant"               # (.ssp) the FMU component, if the package has several
    # trial_timeout = 60.0              # seconds one FMU call (a trial, opening) may take
    # memory_limit = 2048               # MB resident for the worker process hosting the FMU

    [reference]
    kind = "paper_gantry"               # paper_gantry | paper_injection | expression | csv | result
    # expression = "0.06*sin(2*t - pi/3)"   (t = sample times of y(1..N))
    # csv = "ref.csv"; column = "y_d"
    # file = "sim.mat"; variable = "plant.y"; resample = "hold"   (result: Dymola/OpenModelica .mat or a CSV
    # window = [2.0, 7.0]                  with a time column; hold | linear; the window's start is t0)

    [disturbance]
    kind = "none"                       # none | paper_example1 | paper_example2 | paper_example2_fixed_upsilon | csv
    # seed = 7; csv = "tau.csv"; column = "tau"

    [law]
    kind = "smc"                        # p | armstrong | smc | norm_optimal | qfilter | model_inverse | auto
    alpha = 0.5                         # 0 < alpha < 1 (smc, armstrong; p with gamma = "proposed")
    switching = "lyapunov"              # smc: lyapunov | boundary_layer (needs rho)
    gamma = "auto"                      # number, auto (Theorem 3 for this law's own direction, from trial 0)
                                        # or proposed (p, armstrong: the proposed SMC law's gamma*)
    # allow_unsafe_gains = false        # run a gain with rho(I - gamma H) >= 1 or an ill-posed design
    # rho = 0.01                        # smc boundary layer
    # q_weight = 1.0; r_weight = 1e-6; s_weight = 0.0   (norm_optimal; r_weight = "auto": the regularisation rule)
    # learning_filter = "auto"          # qfilter: auto | lead | inverse; lead = "auto" | m; inverse_taps = "auto" | n
    # learning_gain = "auto"; q_order = 2; q_cutoff = "auto"   (qfilter: cutoff as a fraction of Nyquist)
    # learning_rate = 1.0; regularisation = "auto"; q_order = 2; q_cutoff = 1.0   (model_inverse)

    [observer]                          # omit the table for no observer
    gains = 0.2                         # k_i, scalar or list of N, |1 - k_i| < 1
    z0 = "zero"                         # zero | k_e0 (theta_hat_0 = 0) | list of N
    l = "auto"                          # number, or auto (Theorem 3)

    [verify]                            # optional: what `smcilc verify` requires for exit 0
    require = ["optimal", "converges", "learns", "well_posed", "cosim_consistent"]   # the default (gamma-laws)
    tolerance = 1e-3                    # learns: reach this fraction of the initial RMS (above a law's floor)
    growth_bound = 10.0                 # learns: the RMS may never exceed this multiple of the initial RMS
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

from smcilc.cosim.constraints import CONSTRAINT_KEYS, ConstraintConfig, read_constraints
from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.identify import STRUCTURES
from smcilc.cosim.io import FileFormatError, read_toml
from smcilc.cosim.result_file import RESAMPLING
from smcilc.fmus.generate import kinds_of
from smcilc.fmus.spec import bundled_spec_paths, load_spec

SCENARIO_DIR = Path(__file__).parent / "scenarios"
REFERENCE_KINDS = ("paper_gantry", "paper_injection", "expression", "csv", "result")
DISTURBANCE_KINDS = ("none", "paper_example1", "paper_example2", "paper_example2_fixed_upsilon", "csv")
LAW_KINDS = ("p", "armstrong", "smc", "norm_optimal", "qfilter", "model_inverse", "auto")
LEARNING_FILTERS = ("auto", "lead", "inverse")
MAX_Q_ORDER = 8
SWITCHING = ("lyapunov", "boundary_layer")
Z0_KINDS = ("zero", "k_e0")
GAMMA_RULES = ("auto", "proposed")
VERIFY_ANSWERS = ("optimal", "converges", "monotone", "learns", "well_posed", "cosim_consistent", "paper_conditions")
"""The certificate's answers (``smcilc.optim.answers.ANSWERS``; cosim may not import optim, a test keeps them equal)."""
VERIFY_DEFAULT_REQUIRE = ("optimal", "converges", "learns", "well_posed", "cosim_consistent")
"""The default of a gamma-law (p, smc, armstrong); other laws drop ``optimal`` (they have no gain optimum)."""
VERIFY_DEFAULT_TOLERANCE = 1e-3
VERIFY_DEFAULT_GROWTH_BOUND = 10.0
PLANT_KINDS = ("auto", "cs", "me")
SOLVERS = ("cvode", "bdf", "radau", "lsoda")
RESTART_METHODS = ("snapshot", "reset", "reinstantiate")
INPUT_FILE_KEYS = (("plant", "parameters"), ("reference", "csv"), ("reference", "file"), ("disturbance", "csv"))
"""(section, key) of every scenario key naming a file the campaign reads (see :meth:`Scenario.input_files`)."""

class ScenarioError(InputError):
    """A scenario file is invalid; the message names the file, the key and what is allowed."""


DEFAULT_TRIAL_TIMEOUT = 60.0  # seconds: one trial (or opening the FMU) in the worker process
DEFAULT_MEMORY_LIMIT = 2048.0  # MB: resident memory of the worker process hosting the FMU
MIN_MEMORY_LIMIT = 64.0  # MB: below this the worker's Python alone does not fit


@dataclass(frozen=True)
class ScenarioKey:
    """One key of the scenario format: the loader accepts exactly these keys, ``docs/scenario-keys.md`` lists them.

    ``section`` is ``""`` for the top level (where a table is a key too), ``value`` what the key takes,
    ``default`` its value when omitted (``"required"`` when it must be given), ``meaning`` what it does.
    """

    section: str
    name: str
    value: str
    default: str
    meaning: str


def _one_of(choices: tuple[str, ...]) -> str:
    return " | ".join(f'"{c}"' for c in choices)


SCENARIO_SECTIONS = ("", "plant", "reference", "disturbance", "law", "observer", "verify")
SCENARIO_KEYS: tuple[ScenarioKey, ...] = (
    ScenarioKey("", "name", "string", "the file's stem", "the campaign's name (default result folder results/NAME)"),
    ScenarioKey("", "description", "string", '""', "free text, recorded in the manifest"),
    ScenarioKey("", "trials", "integer >= 1", "required", "K, the number of trials"),
    ScenarioKey("", "horizon", "integer >= 1", "required", "N, the samples y(1..N) of one trial"),
    ScenarioKey("", "seed", "integer >= 0", "0", "seeds every random draw (trial k draws from default_rng([seed, k]))"),
    ScenarioKey("", "plant", "table", "required", "which FMU, which variables, how it is run"),
    ScenarioKey("", "reference", "table", "required", "the output to track, y_d"),
    ScenarioKey("", "disturbance", "table", "kind = \"none\"", "the disturbance input's signal per trial"),
    ScenarioKey("", "law", "table", "required", "the learning law and its gains"),
    ScenarioKey("", "observer", "table", "no observer", "the disturbance observer (paper eq. (9))"),
    ScenarioKey("", "verify", "table", "the defaults below", "what `smcilc verify` requires for exit status 0"),
    ScenarioKey("plant", "bundled", "a bundled plant's name (`smcilc fmus list`)", "",
                "a plant this project builds; exactly one of bundled, fmu or parameters = \"*.ssp\""),
    ScenarioKey("plant", "fmi", "2 | 3", "2", "the FMI version a bundled plant is built for (bundled plants only)"),
    ScenarioKey("plant", "fmu", "path", "", "your own FMU, co-simulation or model exchange (relative to the scenario)"),
    ScenarioKey("plant", "input", "variable name, or a list of them (several channels)", '"u"',
                "the control input; FMI 3 array elements as \"u[1]\" "
                "(1-based, row-major)"),
    ScenarioKey("plant", "disturbance", "variable name, or \"\"", '"tau" (bundled), none (your FMU)',
                "the disturbance input; \"\" for none"),
    ScenarioKey("plant", "output", "variable name, or a list of them (several channels)", '"y"',
                "the output (a local only with allow_local_output)"),
    ScenarioKey("plant", "allow_local_output", "boolean", "false", "accept a local variable as the output"),
    ScenarioKey("plant", "step_size", "number > 0", "the FMU's DefaultExperiment stepSize", "the sample time h"),
    ScenarioKey("plant", "start_values", "table: name = value", "{}", "start values of any FMI type, set before "
                "initialisation (arrays as nested lists, FMI 3 structural parameters first)"),
    ScenarioKey("plant", "identification_amplitude", "number > 0, or \"auto\"", '"auto"',
                "the impulse size for identifying H (auto: from the input's nominal, start, min/max)"),
    ScenarioKey("plant", "lifted_model", _one_of(STRUCTURES), '"auto"',
                "how H is identified and held (auto: Toeplitz when the plant is linear and time invariant)"),
    ScenarioKey("plant", "kind", _one_of(PLANT_KINDS), '"auto"',
                "co-simulation or model exchange (auto: co-simulation when the FMU has it)"),
    ScenarioKey("plant", "solver", _one_of(SOLVERS), '"cvode"', "model exchange: the integrator (cvode: SUNDIALS "
                "from fmpy; the others scipy's solve_ivp)"),
    ScenarioKey("plant", "tolerance", "0 < number < 1", "1e-8", "model exchange: relative tolerance (absolute: "
                "tolerance x each state's nominal)"),
    ScenarioKey("plant", "max_step", "number > 0", "the sample time", "model exchange: the largest integrator step"),
    ScenarioKey("plant", "restart", _one_of(RESTART_METHODS), "the best, checked",
                "force how each trial restarts from the initial state"),
    ScenarioKey("plant", "trial_timeout", "number > 0 (seconds)", f"{DEFAULT_TRIAL_TIMEOUT:g}",
                "the longest one FMU trial (or opening the FMU) may take; `--trial-timeout` overrides it"),
    ScenarioKey("plant", "memory_limit", f"number >= {MIN_MEMORY_LIMIT:g} (MB)", f"{DEFAULT_MEMORY_LIMIT:g}",
                "resident memory of the worker process hosting the FMU; `--memory-limit` overrides it"),
    ScenarioKey("plant", "parameters", "path to .ssv or .ssp", "", "an SSP parameter set applied as start values "
                "(start_values win), or an SSP package bringing the plant FMU and its parameter sets"),
    ScenarioKey("plant", "component", "string", "the package's only FMU", ".ssp only: the FMU component"),
    ScenarioKey("reference", "kind", _one_of(REFERENCE_KINDS), "required", "where y_d comes from"),
    ScenarioKey("reference", "expression", "numpy-style expression in t", "", "kind = \"expression\": y_d(t) at "
                "the output instants t"),
    ScenarioKey("reference", "csv", "path", "", "kind = \"csv\": a CSV file with N rows"),
    ScenarioKey("reference", "column", "string", "", "kind = \"csv\": the column holding y_d"),
    ScenarioKey("reference", "file", "path", "", "kind = \"result\": a Dymola/OpenModelica .mat or a CSV with a "
                "time column"),
    ScenarioKey("reference", "variable", "string", "", "kind = \"result\": the variable to track"),
    ScenarioKey("reference", "resample", _one_of(RESAMPLING), "", "kind = \"result\" (required): how the result is "
                "sampled at the trial's instants"),
    ScenarioKey("reference", "window", "[start, end]", "the result's own time", "kind = \"result\": the part of the "
                "result used, its start at the trial's start"),
    ScenarioKey("disturbance", "kind", _one_of(DISTURBANCE_KINDS), "required",
                "the disturbance (Example 2's upsilon redrawn every trial, or drawn once per campaign)"),
    ScenarioKey("disturbance", "seed", "integer >= 0", "the scenario's seed", "seeds the disturbance's draws"),
    ScenarioKey("disturbance", "csv", "path", "", "kind = \"csv\": one column per trial, or column = NAME"),
    ScenarioKey("disturbance", "column", "string", "", "kind = \"csv\": the same column every trial"),
    ScenarioKey("law", "kind", _one_of(LAW_KINDS), "required", "the learning law"),
    ScenarioKey("law", "alpha", "0 < number < 1", "", "smc, armstrong (required); p only with gamma = \"proposed\""),
    ScenarioKey("law", "switching", _one_of(SWITCHING), '"lyapunov"', "smc: the reaching/sliding switch "
                "(lyapunov: Remark 7; boundary_layer needs rho)"),
    ScenarioKey("law", "rho", "number > 0", "", "smc with switching = \"boundary_layer\": the layer's width"),
    ScenarioKey("law", "gamma", "number, " + _one_of(GAMMA_RULES), '"auto"', "the learning gain (auto: Theorem 3 "
                "for this law's own direction; proposed: the proposed SMC law's gamma*, p and armstrong)"),
    ScenarioKey("law", "allow_unsafe_gains", "boolean", "false", "run a designed gain with rho(I - gamma H) >= 1 "
                "or an ill-posed design"),
    ScenarioKey("law", "q_weight", "number > 0", "1.0", "norm_optimal: the error weight q"),
    ScenarioKey("law", "r_weight", "number > 0, or \"auto\"", "required (norm_optimal)",
                "norm_optimal: the input-change weight r (auto: the regularisation rule)"),
    ScenarioKey("law", "s_weight", "number >= 0", "0", "norm_optimal: the input weight s (leaves a floor, adds "
                "robustness)"),
    ScenarioKey("law", "learning_filter", _one_of(LEARNING_FILTERS), '"auto"',
                "qfilter: the learning filter L (lead: gain q^lead; inverse: gain h^-1, truncated)"),
    ScenarioKey("law", "lead", "0 <= integer <= N-1, or \"auto\"", '"auto"',
                "qfilter with learning_filter = \"lead\": samples beyond the relative degree"),
    ScenarioKey("law", "inverse_taps", "1 <= integer <= N, or \"auto\"", '"auto"',
                "qfilter with learning_filter = \"inverse\": taps of the truncated inverse"),
    ScenarioKey("law", "learning_gain", "non-zero number, or \"auto\"", '"auto"',
                "qfilter: the gain of L (auto: minimises max |Q (1 - L G)|)"),
    ScenarioKey("law", "q_order", f"integer 1..{MAX_Q_ORDER}", "2",
                "qfilter, model_inverse: the Butterworth order of one pass of Q"),
    ScenarioKey("law", "q_cutoff", "0 < number <= 1, or \"auto\" (qfilter)", '"auto" (qfilter), 1 (model_inverse)',
                "qfilter, model_inverse: Q's cutoff as a fraction of Nyquist (1: no Q; auto: the widest band)"),
    ScenarioKey("law", "learning_rate", "0 < number < 2", "1.0", "model_inverse: the learning rate beta"),
    ScenarioKey("law", "coupling", '"full" | "diagonal"', '"full"', "several channels: the law uses the whole "
                "block-lifted H (full), or one learner per input-output pair i -> i (diagonal)"),
    ScenarioKey("law", "regularisation", "number > 0, or \"auto\"", '"auto"',
                "model_inverse: eps / ||H||_2^2 (auto: the regularisation rule)"),
    ScenarioKey("law", "u_min", 'number, "declared" or "none"', '"declared" (norm_optimal; "none" with the observer)',
                "lower bound of the learned input (declared: the input variable's declared min, if any)"),
    ScenarioKey("law", "u_max", 'number, "declared" or "none"', '"declared" (norm_optimal; "none" with the observer)',
                "upper bound of the learned input (declared: the input variable's declared max, if any)"),
    ScenarioKey("law", "du_max", "number > 0", "none", "largest change of the input from one sample to the next "
                "within a trial"),
    ScenarioKey("law", "y_min", "number", "none", "norm_optimal: lower bound of the predicted output"),
    ScenarioKey("law", "y_max", "number", "none", "norm_optimal: upper bound of the predicted output"),
    ScenarioKey("law", "project", "boolean", "false", "p / qfilter: project each update onto u_min, u_max, du_max "
                "(a heuristic; norm_optimal solves the bounded problem itself)"),
    ScenarioKey("observer", "gains", "number, or a list of N numbers", "required", "k_i, each |1 - k_i| < 1"),
    ScenarioKey("observer", "z0", _one_of(Z0_KINDS) + ", or a list of N numbers", '"zero"',
                "the observer's initial state (k_e0: theta_hat_0 = 0)"),
    ScenarioKey("observer", "l", "number, or \"auto\"", '"auto"', "the compensation gain (auto: Theorem 3)"),
    ScenarioKey("verify", "require", "list of " + _one_of(VERIFY_ANSWERS),
                "[" + ", ".join(f'"{a}"' for a in VERIFY_DEFAULT_REQUIRE) + "]",
                "the answers that must be yes for exit status 0 (the default without optimal for a law that has no "
                "gain optimum)"),
    ScenarioKey("verify", "tolerance", "number > 0", f"{VERIFY_DEFAULT_TOLERANCE:g}",
                "learns: the fraction of the initial RMS to reach (above a Q-filtered law's floor)"),
    ScenarioKey("verify", "growth_bound", "number >= 1", f"{VERIFY_DEFAULT_GROWTH_BOUND:g}",
                "learns: the RMS may never exceed this multiple of the initial RMS"),
)
"""Every scenario key; :func:`load_scenario` refuses any other, and ``make docs`` writes the table from it."""

_KEYS = {section: {k.name for k in SCENARIO_KEYS if k.section == section} for section in SCENARIO_SECTIONS}




@dataclass(frozen=True)
class PlantConfig:
    """The ``[plant]`` table: which FMU, which variables, how to run it (see the module docstring).

    ``kind`` is ``"auto"`` (co-simulation when the FMU declares it, else model exchange), ``"cs"`` or
    ``"me"``; ``solver``/``tolerance``/``max_step`` apply to model exchange (None: the defaults of
    :class:`smcilc.cosim.fmi.me.MePlant`); ``restart`` None means the best method, checked by a repeat trial.
    ``trial_timeout`` and ``memory_limit`` bound the worker process that hosts the FMU.  ``parameters`` is an
    SSP parameter set (``.ssv``, or an ``.ssp`` package whose ``component`` is the plant: ``fmu`` is then the
    package's FMU, extracted to the FMU cache), applied as start values (:mod:`smcilc.cosim.fmi.ssp`).  Frozen and
    picklable: the worker process (:mod:`smcilc.cosim.fmi.worker`) builds its plant from it.
    """

    bundled: str | None
    fmi: int
    fmu: str | None
    input: str | tuple[str, ...]
    disturbance: str | None
    output: str | tuple[str, ...]
    step_size: float | None
    start_values: dict
    identification_amplitude: float | str
    lifted_model: str = "auto"
    kind: str = "auto"
    solver: str | None = None
    tolerance: float | None = None
    max_step: float | None = None
    restart: str | None = None
    allow_local_output: bool = False
    trial_timeout: float = DEFAULT_TRIAL_TIMEOUT
    memory_limit: float = DEFAULT_MEMORY_LIMIT
    parameters: str | None = None
    component: str | None = None

    @property
    def inputs(self) -> tuple[str, ...]:
        """The control inputs, in order (one for a SISO plant)."""
        return (self.input,) if isinstance(self.input, str) else tuple(self.input)

    @property
    def outputs(self) -> tuple[str, ...]:
        """The outputs, in order (one for a SISO plant)."""
        return (self.output,) if isinstance(self.output, str) else tuple(self.output)

    @property
    def mimo(self) -> bool:
        """Several inputs or outputs: ``input`` and ``output`` are then tuples (lists in the file), else strings."""
        return not isinstance(self.input, str)


@dataclass(frozen=True)
class ReferenceConfig:
    """The ``[reference]`` table; ``kind = "result"``: ``variable`` of the result ``file`` (``.mat`` or ``.csv``),
    resampled by ``resample`` (hold | linear), the ``window`` (start, end) of result time mapped onto the trial."""

    kind: str
    expression: str | None = None
    csv: str | None = None
    column: str | None = None
    file: str | None = None
    variable: str | None = None
    window: tuple[float, float] | None = None
    resample: str | None = None


@dataclass(frozen=True)
class DisturbanceConfig:
    kind: str
    seed: int
    csv: str | None = None
    column: str | None = None


@dataclass(frozen=True)
class LawConfig:
    """The ``[law]`` table; keys a law does not use are None (see docs/scenario-keys.md and docs/certificates.md).

    ``r_weight``, ``lead``, ``inverse_taps``, ``learning_gain``, ``q_cutoff`` (qfilter) and ``regularisation``
    may be ``"auto"`` (designed from trial 0, :mod:`smcilc.cosim.law_design`); ``regularisation`` is relative to
    ``||H||_2^2``.

    For a plant with several channels (:attr:`PlantConfig.mimo`): ``gamma`` may be an m x p gain matrix (a tuple
    of m rows), ``q_weight`` / ``r_weight`` a p x p / m x m weight matrix (a list of numbers in the file is its
    diagonal), and ``coupling`` is ``"full"`` (the law uses the whole block-lifted H) or ``"diagonal"`` (one
    independent learner per channel pair i -> i, each on its own H_ii); None for a SISO plant.
    """

    kind: str
    alpha: float | None
    switching: str | None
    rho: float | None
    gamma: float | str | None
    q_weight: float | None
    r_weight: float | str | None
    allow_unsafe_gains: bool = False
    s_weight: float | None = None
    learning_filter: str | None = None
    lead: int | str | None = None
    inverse_taps: int | str | None = None
    learning_gain: float | str | None = None
    q_order: int | None = None
    q_cutoff: float | str | None = None
    learning_rate: float | None = None
    regularisation: float | str | None = None
    coupling: str | None = None
    constraints: ConstraintConfig | None = None  # smcilc.cosim.constraints (None: no constraint key given)


@dataclass(frozen=True)
class ObserverConfig:
    gains: float | tuple[float, ...]
    z0: str | tuple[float, ...]
    l: float | str  # noqa: E741 - the paper's compensation gain


@dataclass(frozen=True)
class VerifyConfig:
    """``[verify]``: what ``smcilc verify`` requires for exit status 0.

    ``require`` None means the law's default (:data:`VERIFY_DEFAULT_REQUIRE`, without ``optimal`` for a law
    that has no gain optimum); ``tolerance`` and ``growth_bound`` decide the ``learns`` answer (fractions and
    multiples of the campaign's initial RMS).
    """

    require: tuple[str, ...] | None = None
    tolerance: float = VERIFY_DEFAULT_TOLERANCE
    growth_bound: float = VERIFY_DEFAULT_GROWTH_BOUND


@dataclass(frozen=True)
class Scenario:
    """A validated scenario; paths inside are absolute."""

    path: str
    name: str
    description: str
    trials: int
    horizon: int
    seed: int
    plant: PlantConfig
    reference: ReferenceConfig
    disturbance: DisturbanceConfig
    law: LawConfig
    observer: ObserverConfig | None
    verify: VerifyConfig = VerifyConfig()

    def to_dict(self) -> dict:
        """The resolved scenario as plain JSON-able data."""
        return asdict(self)

    def input_files(self) -> dict[str, str]:
        """The files whose content decides the campaign, by scenario key (``"reference.csv"``, ...).

        Every campaign identity (checkpoints, regression fingerprints) hashes their content, not their path.
        """
        data = self.to_dict()
        return {f"{section}.{key}": data[section][key] for section, key in INPUT_FILE_KEYS
                if data.get(section) and data[section].get(key)}

    def replace(self, **changes) -> Scenario:
        """A copy with top-level fields or whole sections replaced."""
        return Scenario(**{**self.__dict__, **changes})


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, key: str, message: str) -> ScenarioError:
        return ScenarioError(f"{self.path}: key '{key}': {message}")

    def table(self, data: dict, section: str, required: bool = True) -> dict | None:
        if section not in data:
            if required:
                raise ScenarioError(f"{self.path}: missing table [{section}]")
            return None
        value = data[section]
        if not isinstance(value, dict):
            raise self.fail(section, "expected a table")
        self.known(value, section)
        return value

    def known(self, table: dict, section: str) -> None:
        unknown = sorted(set(table) - _KEYS[section])
        if unknown:
            key = f"{section}.{unknown[0]}" if section else unknown[0]
            raise self.fail(key, f"unknown key; allowed: {', '.join(sorted(_KEYS[section]))}")

    def choice(self, table: dict, key: str, allowed: tuple[str, ...], section: str, default: str | None = None) -> str:
        value = table.get(key, default)
        if value not in allowed:
            raise self.fail(f"{section}.{key}", f"expected one of {', '.join(allowed)}, found {value!r}")
        return value

    def number(self, table: dict, key: str, section: str, *, low: float | None = None, high: float | None = None,
               open_low: bool = True, open_high: bool = True, default=None, auto: bool = False, required=False):
        full = f"{section}.{key}" if section else key
        value = table.get(key, default)
        if value is None:
            if required:
                raise self.fail(full, "missing")
            return None
        if auto and value == "auto":
            return "auto"
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            allowed = "a finite number" + (" or \"auto\"" if auto else "")
            raise self.fail(full, f"expected {allowed}, found {value!r}")
        bad_low = low is not None and (value <= low if open_low else value < low)
        bad_high = high is not None and (value >= high if open_high else value > high)
        if bad_low or bad_high:
            lo = "" if low is None else f"{low} {'<' if open_low else '<='} "
            hi = "" if high is None else f" {'<' if open_high else '<='} {high}"
            raise self.fail(full, f"expected {lo}{key}{hi}, found {value!r}")
        return float(value)

    def integer(self, table: dict, key: str, section: str, low: int, default=None) -> int:
        full = f"{section}.{key}" if section else key
        value = table.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise self.fail(full, f"expected an integer >= {low}, found {value!r}")
        return value

    def string(self, table: dict, key: str, section: str, default=None, required=False) -> str | None:
        value = table.get(key, default)
        if value is None and not required:
            return None
        if not isinstance(value, str) or not value:
            raise self.fail(f"{section}.{key}", f"expected a non-empty string, found {value!r}")
        return value

    def file(self, table: dict, key: str, section: str) -> str:
        name = self.string(table, key, section, required=True)
        path = (self.path.parent / name).resolve()
        if not path.is_file():
            raise self.fail(f"{section}.{key}", f"file not found: {path}")
        return str(path)


def _parameter_set(r: _Reader, t: dict, bundled: str | None, has_fmu: bool) -> tuple[str | None, ...]:
    """``[plant] parameters`` (and ``component``): the file, the component and, for a package, its FMU extracted."""
    from smcilc.cosim.fmi.archive import FmuInputError
    from smcilc.cosim.fmi.ssp import extract_fmu, read_parameter_set
    from smcilc.fmus.build import default_fmu_dir

    if "parameters" not in t:
        if "component" in t:
            raise r.fail("plant.component", "only with parameters = \"<package>.ssp\"")
        return None, None, None
    path = r.file(t, "parameters", "plant")
    package = Path(path).suffix.lower() == ".ssp"
    if Path(path).suffix.lower() not in (".ssv", ".ssp"):
        raise r.fail("plant.parameters", f"expected an SSP parameter set (.ssv) or package (.ssp), found {path}")
    if not package and "component" in t:
        raise r.fail("plant.component", "only with parameters = \"<package>.ssp\"")
    if package and (bundled is not None or has_fmu):
        raise r.fail("plant.parameters", "an .ssp package brings the plant FMU: give no 'bundled' or 'fmu' with it")
    component = r.string(t, "component", "plant")
    try:
        parameter_set = read_parameter_set(path, component)
        fmu = str(extract_fmu(parameter_set, default_fmu_dir() / "ssp")) if package else None
    except FmuInputError as exc:  # a damaged package or parameter set, one that is not SSP
        raise ScenarioError(f"{r.path}: key 'plant.parameters': {exc}") from None
    return path, parameter_set.component, fmu


def _plant(r: _Reader, t: dict) -> PlantConfig:
    bundled = r.string(t, "bundled", "plant")
    has_fmu = "fmu" in t
    parameters, component, package_fmu = _parameter_set(r, t, bundled, has_fmu)
    if (bundled is None) == (not has_fmu) and package_fmu is None:
        raise r.fail("plant", "give exactly one of 'bundled' (a plant name), 'fmu' (a path) or 'parameters' "
                              "(an .ssp package holding the FMU)")
    if bundled is not None:
        names = tuple(bundled_spec_paths())
        if bundled not in names:
            raise r.fail("plant.bundled", f"expected one of {', '.join(names)}, found {bundled!r}")
    fmi = t.get("fmi", 2)
    if fmi not in (2, 3):
        raise r.fail("plant.fmi", f"expected 2 or 3, found {fmi!r}")
    if bundled is None and "fmi" in t:
        raise r.fail("plant.fmi", "only for bundled plants; a user FMU declares its own FMI version")
    start_values = t.get("start_values", {})
    if not isinstance(start_values, dict):
        raise r.fail("plant.start_values", f"expected a table of start values by variable name, found {start_values!r}")
    for name, value in start_values.items():
        if not _start_value_ok(value):
            raise r.fail(f'plant.start_values."{name}"', "expected a number, boolean, string or (nested) list of "
                                                         f"them, found {value!r}")
    inputs, outputs = _names(r, t, "input", "u"), _names(r, t, "output", "y")
    mimo = len(inputs) > 1 or len(outputs) > 1
    disturbance = t.get("disturbance", "tau" if bundled is not None else "")
    if not isinstance(disturbance, str):
        raise r.fail("plant.disturbance", f"expected a variable name, or \"\" for none, found {disturbance!r}")
    kind = r.choice(t, "kind", PLANT_KINDS, "plant", "auto")
    if bundled is not None and kind == "me" and "me" not in kinds_of(load_spec(bundled_spec_paths()[bundled])):
        raise r.fail("plant.kind", f"bundled plant {bundled!r} has no model exchange variant (only continuous "
                                   "plants do: positioning_stage); use kind = \"cs\"")
    solver = r.choice(t, "solver", SOLVERS, "plant", "cvode") if "solver" in t else None
    restart = r.choice(t, "restart", RESTART_METHODS, "plant") if "restart" in t else None
    local = t.get("allow_local_output", False)
    if not isinstance(local, bool):
        raise r.fail("plant.allow_local_output", f"expected true or false, found {local!r}")
    if kind == "cs":
        for key in ("solver", "tolerance", "max_step"):
            if key in t:
                raise r.fail(f"plant.{key}", 'only for model exchange (kind = "me" or "auto" on an ME-only FMU)')
    return PlantConfig(
        bundled=bundled, fmi=fmi, fmu=r.file(t, "fmu", "plant") if has_fmu else package_fmu,
        input=inputs if mimo else inputs[0], disturbance=disturbance or None,
        output=outputs if mimo else outputs[0], step_size=r.number(t, "step_size", "plant", low=0.0),
        start_values=dict(start_values),
        identification_amplitude=r.number(t, "identification_amplitude", "plant", low=0.0, default="auto", auto=True),
        lifted_model=r.choice(t, "lifted_model", STRUCTURES, "plant", "auto"),
        kind=kind, solver=solver, tolerance=r.number(t, "tolerance", "plant", low=0.0, high=1.0),
        max_step=r.number(t, "max_step", "plant", low=0.0), restart=restart, allow_local_output=local,
        trial_timeout=r.number(t, "trial_timeout", "plant", low=0.0, default=DEFAULT_TRIAL_TIMEOUT),
        memory_limit=r.number(t, "memory_limit", "plant", low=MIN_MEMORY_LIMIT, open_low=False,
                              default=DEFAULT_MEMORY_LIMIT),
        parameters=parameters, component=component,
    )


def _names(r: _Reader, t: dict, key: str, default: str) -> tuple[str, ...]:
    """``plant.input`` / ``plant.output``: one variable name, or a list of distinct names (several channels)."""
    value = t.get(key, default)
    full = f"plant.{key}"
    if isinstance(value, str):
        return (r.string(t, key, "plant", default),)
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise r.fail(full, f"expected a variable name or a non-empty list of variable names, found {value!r}")
    for i, name in enumerate(value):
        if name in value[:i]:
            raise r.fail(full, f"{name!r} is listed twice; name each {key} once")
    return tuple(value)


def _result_reference(r: _Reader, t: dict) -> dict:
    """``kind = "result"``: file, variable, resample, optional window; the file is read and the window checked."""
    from smcilc.cosim.result_file import RESAMPLING, ResultFileError, check_window, read_trajectory

    path = r.file(t, "file", "reference")
    variable = _one_or_many(r, t, "variable")
    if "resample" not in t:
        raise r.fail("reference.resample", f"missing; expected one of {', '.join(RESAMPLING)} (how the result is "
                                           "sampled at the trial's instants)")
    method = r.choice(t, "resample", RESAMPLING, "reference")
    window = t.get("window")
    if window is not None:
        ok = (isinstance(window, list) and len(window) == 2
              and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in window))
        if not ok or not window[0] < window[1]:
            raise r.fail("reference.window", f"expected [start, end] with start < end (result time), found {window!r}")
        window = (float(window[0]), float(window[1]))
    try:
        for name in (variable,) if isinstance(variable, str) else variable:
            check_window(read_trajectory(path, name), window, 1e-9 * (window[1] - window[0]) if window else 0.0)
    except ResultFileError as exc:
        raise ScenarioError(f"{r.path}: key 'reference.file': {exc}") from None
    return {"file": path, "variable": variable, "window": window, "resample": method}


def _one_or_many(r: _Reader, t: dict, key: str) -> str | tuple[str, ...]:
    """A ``[reference]`` string key, or a list of them (one per output); a list of one is that string."""
    value = t.get(key)
    if isinstance(value, list):
        if not value or not all(isinstance(v, str) and v for v in value):
            raise r.fail(f"reference.{key}", f"expected a non-empty string or a list of them (one per output), "
                                             f"found {value!r}")
        return value[0] if len(value) == 1 else tuple(value)
    return r.string(t, key, "reference", required=True)


REFERENCE_PER_OUTPUT = {"expression": "expression", "csv": "column", "result": "variable"}
"""The ``[reference]`` key that names one signal per output, by reference kind."""


def _check_channels(r: _Reader, plant: PlantConfig, ref: ReferenceConfig, observer: ObserverConfig | None) -> None:
    """One reference per output; the observer only for a single-input single-output plant."""
    outputs = plant.outputs
    key = REFERENCE_PER_OUTPUT.get(ref.kind)
    if key is None:
        if len(outputs) > 1:
            raise r.fail("reference.kind", f"{ref.kind!r} is one signal (the paper's example), but plant.output names "
                                           f"{len(outputs)} outputs ({', '.join(outputs)}); give one reference per "
                                           f"output: kind = \"expression\", \"csv\" or \"result\" with a list")
    else:
        value = getattr(ref, key)
        count = 1 if isinstance(value, str) else len(value)
        if count != len(outputs):
            raise r.fail(f"reference.{key}", f"expected {len(outputs)} (one per output of plant.output: "
                                             f"{', '.join(outputs)}), found {count}")
    if plant.mimo and observer is not None:
        raise r.fail("observer", "the disturbance observer (paper eq. (9)) is defined for single-input single-output "
                                 f"plants; this plant has {len(plant.inputs)} input(s) and {len(outputs)} output(s): "
                                 "remove [observer]")


def _start_value_ok(value) -> bool:
    if isinstance(value, list):
        return all(_start_value_ok(v) for v in value)
    if isinstance(value, float):
        return math.isfinite(value)
    return isinstance(value, (bool, int, str))


def _law(r: _Reader, t: dict, horizon: int, has_observer: bool = False) -> LawConfig:
    kind = r.choice(t, "kind", LAW_KINDS, "law")
    has_gamma = kind in ("p", "armstrong", "smc")
    switching = rho = q = rr = gamma = None
    if has_gamma:
        gamma = t.get("gamma", "auto")
        if gamma == "proposed" and kind == "smc":
            raise r.fail("law.gamma", "\"proposed\" takes the proposed (smc) law's gamma* for another law; "
                                      "for kind = \"smc\" that is gamma = \"auto\"")
        if isinstance(gamma, str) and gamma not in GAMMA_RULES:
            raise r.fail("law.gamma", f"expected a finite number, \"auto\" or \"proposed\", found {gamma!r}")
        if gamma != "proposed":
            gamma = r.number(t, "gamma", "law", default="auto", auto=True)
    needs_alpha = kind in ("armstrong", "smc") or gamma == "proposed"
    if kind == "p" and "alpha" in t and gamma == "auto":  # before gamma = "proposed" existed it meant the SMC gain
        raise r.fail("law.alpha", "not used by law kind 'p' unless gamma = \"proposed\" (the proposed law's "
                                  "gamma*, the paper's k1 = gamma_opt); with gamma = \"auto\" P-ILC designs its own "
                                  "gain")
    alpha = r.number(t, "alpha", "law", low=0.0, high=1.0, required=needs_alpha)
    allow_unsafe = t.get("allow_unsafe_gains", False)
    if not isinstance(allow_unsafe, bool):
        raise r.fail("law.allow_unsafe_gains", f"expected true or false, found {allow_unsafe!r}")
    if kind == "smc":
        switching = r.choice(t, "switching", SWITCHING, "law", "lyapunov")
        if switching == "boundary_layer":
            rho = r.number(t, "rho", "law", low=0.0, required=True)
        elif "rho" in t:
            raise r.fail("law.rho", "only used with switching = \"boundary_layer\"")
    extra: dict = {}
    if kind == "norm_optimal":
        q = r.number(t, "q_weight", "law", low=0.0, default=1.0)
        rr = r.number(t, "r_weight", "law", low=0.0, required=True, auto=True)
        extra["s_weight"] = r.number(t, "s_weight", "law", low=0.0, open_low=False)
    if kind == "qfilter":
        extra = _qfilter_keys(r, t, horizon)
    if kind == "model_inverse":
        extra = {"learning_rate": r.number(t, "learning_rate", "law", low=0.0, high=2.0, default=1.0),
                 "regularisation": r.number(t, "regularisation", "law", low=0.0, default="auto", auto=True),
                 "q_order": _int_in(r, t, "q_order", 1, MAX_Q_ORDER, 2),
                 "q_cutoff": r.number(t, "q_cutoff", "law", low=0.0, high=1.0, open_high=False, default=1.0)}
    uses = {"switching": ("smc",), "rho": ("smc",), "q_weight": ("norm_optimal",), "r_weight": ("norm_optimal",),
            "s_weight": ("norm_optimal",), "learning_filter": ("qfilter",), "lead": ("qfilter",),
            "inverse_taps": ("qfilter",), "learning_gain": ("qfilter",), "q_order": ("qfilter", "model_inverse"),
            "q_cutoff": ("qfilter", "model_inverse"), "learning_rate": ("model_inverse",),
            "regularisation": ("model_inverse",)}
    for key in sorted(t):
        ok = has_gamma if key in ("gamma", "alpha", "allow_unsafe_gains") else kind in uses.get(key, LAW_KINDS)
        if not ok:
            raise r.fail(f"law.{key}", f"not used by law kind {kind!r}")
    return LawConfig(kind=kind, alpha=alpha, switching=switching, rho=rho, gamma=gamma, q_weight=q, r_weight=rr,
                     allow_unsafe_gains=allow_unsafe, **extra,
                     constraints=read_constraints(t, kind, has_observer, r.fail))


def _int_in(r: _Reader, t: dict, key: str, low: int, high: int, default=None, auto: bool = False):
    """An integer ``low <= value <= high`` of ``[law]`` (or "auto" where allowed)."""
    value = t.get(key, default)
    if auto and value == "auto":
        return "auto"
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        allowed = f"an integer {low} <= {key} <= {high}" + (' or "auto"' if auto else "")
        raise r.fail(f"law.{key}", f"expected {allowed}, found {value!r}")
    return value


def _qfilter_keys(r: _Reader, t: dict, horizon: int) -> dict:
    shape = r.choice(t, "learning_filter", LEARNING_FILTERS, "law", "auto")
    for key, needs in (("lead", "lead"), ("inverse_taps", "inverse")):
        if key in t and shape != needs:
            raise r.fail(f"law.{key}", f"only with learning_filter = \"{needs}\" (found {shape!r})")
    gain = t.get("learning_gain", "auto")
    if gain != "auto" and (isinstance(gain, bool) or not isinstance(gain, (int, float)) or not math.isfinite(gain)
                           or gain == 0):
        raise r.fail("law.learning_gain", f"expected a finite non-zero number or \"auto\", found {gain!r}")
    lead = _int_in(r, t, "lead", 0, horizon - 1, "auto", auto=True) if shape == "lead" else None
    taps = _int_in(r, t, "inverse_taps", 1, horizon, "auto", auto=True) if shape == "inverse" else None
    return {"learning_filter": shape, "lead": lead, "inverse_taps": taps,
            "learning_gain": gain if gain == "auto" else float(gain),
            "q_order": _int_in(r, t, "q_order", 1, MAX_Q_ORDER, 2),
            "q_cutoff": r.number(t, "q_cutoff", "law", low=0.0, high=1.0, open_high=False, default="auto", auto=True)}


MIMO_LAW_KINDS = ("p", "qfilter", "model_inverse", "norm_optimal")
"""The laws defined for plants with several inputs or outputs (the SMC-ILC and Armstrong laws are SISO)."""
COUPLINGS = ("full", "diagonal")


def _mimo_law(r: _Reader, t: dict, plant: PlantConfig, horizon: int) -> LawConfig:
    """``[law]`` of a plant with several channels: P-type with a gain matrix, Q-filtered with a gain matrix and a
    lead, model-inverse, norm-optimal with weight matrices."""
    m, p = len(plant.inputs), len(plant.outputs)
    kind = r.choice(t, "kind", LAW_KINDS, "law")
    if kind not in MIMO_LAW_KINDS:
        what = {"smc": "the SMC-ILC law is defined by the paper for single-input single-output plants",
                "armstrong": "the Armstrong-type law (a reconstruction) is defined for single-input single-output "
                             "plants"}.get(kind, f"law kind {kind!r} is built for single-input single-output plants "
                                             "only (not yet for several channels)")
        raise r.fail("law.kind", f"{what}, and this plant has {m} input(s) and {p} output(s) (plant.input, "
                                 f"plant.output); use one of {', '.join(MIMO_LAW_KINDS)}")
    coupling = r.choice(t, "coupling", COUPLINGS, "law", "full")
    if coupling == "diagonal" and kind in ("qfilter", "model_inverse"):
        raise r.fail("law.coupling", f"\"diagonal\" (independent learners) is for kind = \"p\" and "
                                     f"\"norm_optimal\"; the {kind} law learns on the whole H")
    if coupling == "diagonal" and m != p:
        raise r.fail("law.coupling", f"\"diagonal\" pairs input i with output i, so it needs as many inputs as outputs;"
                                     f" found {m} inputs and {p} outputs")
    gamma = q = rr = None
    allow_unsafe = t.get("allow_unsafe_gains", False)
    if not isinstance(allow_unsafe, bool):
        raise r.fail("law.allow_unsafe_gains", f"expected true or false, found {allow_unsafe!r}")
    extra: dict = {}
    if kind == "p":
        gamma = _gain_matrix(r, t, m, p, coupling)
    elif kind == "norm_optimal":
        q = _weight(r, t, "q_weight", p, "output", 1.0)
        rr = _weight(r, t, "r_weight", m, "input", None)
    elif kind == "qfilter":
        extra = {"learning_gain": _gain_matrix(r, t, m, p, coupling, "learning_gain"),
                 "lead": _int_in(r, t, "lead", 0, max(horizon - 1, 0), 0),
                 "q_order": _int_in(r, t, "q_order", 1, MAX_Q_ORDER, 2),
                 "q_cutoff": r.number(t, "q_cutoff", "law", low=0.0, high=1.0, open_high=False, default="auto",
                                      auto=True)}
    else:
        extra = {"learning_rate": r.number(t, "learning_rate", "law", low=0.0, high=2.0, default=1.0),
                 "regularisation": r.number(t, "regularisation", "law", low=0.0, default="auto", auto=True),
                 "q_order": _int_in(r, t, "q_order", 1, MAX_Q_ORDER, 2),
                 "q_cutoff": r.number(t, "q_cutoff", "law", low=0.0, high=1.0, open_high=False, default=1.0)}
    uses = {"gamma": ("p",), "allow_unsafe_gains": ("p",), "q_weight": ("norm_optimal",),
            "r_weight": ("norm_optimal",), "learning_gain": ("qfilter",), "lead": ("qfilter",),
            "q_order": ("qfilter", "model_inverse"), "q_cutoff": ("qfilter", "model_inverse"),
            "learning_rate": ("model_inverse",), "regularisation": ("model_inverse",)}
    for key in sorted(t):
        if key not in ("kind", "coupling") and kind not in uses.get(key, ()):
            raise r.fail(f"law.{key}", f"not used by law kind {kind!r} on a plant with several channels")
    return LawConfig(kind=kind, alpha=None, switching=None, rho=None, gamma=gamma, q_weight=q, r_weight=rr,
                     allow_unsafe_gains=allow_unsafe, coupling=coupling, **extra)


def _matrix(value, rows: int, columns: int) -> tuple[tuple[float, ...], ...] | None:
    """A rows x columns nested list of finite numbers as a tuple of rows (None if it is not one)."""
    if not isinstance(value, list) or len(value) != rows:
        return None
    out = []
    for row in value:
        if not isinstance(row, list) or len(row) != columns or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in row):
            return None
        out.append(tuple(float(x) for x in row))
    return tuple(out)


def _gain_matrix(r: _Reader, t: dict, m: int, p: int, coupling: str, key: str = "gamma"):
    """A learning gain on several channels (``gamma``, ``learning_gain``): "auto", a number (gamma I, m = p) or an
    m x p matrix."""
    gamma = t.get(key, "auto")
    if gamma == "auto":
        return gamma
    full = f"law.{key}"
    if isinstance(gamma, (int, float)) and not isinstance(gamma, bool) and math.isfinite(gamma):
        if m != p:
            raise r.fail(full, f"a number means gamma I, which needs as many inputs as outputs (found {m} and {p}); "
                               f"give an {m} x {p} matrix (a list of {m} rows of {p} numbers) or \"auto\"")
        return float(gamma)
    matrix = _matrix(gamma, m, p)
    if matrix is None:
        raise r.fail(full, f"expected \"auto\", a number or an {m} x {p} gain matrix (a list of {m} rows of {p} "
                           f"numbers: input i from the error of output j), found {gamma!r}")
    if coupling == "diagonal":
        raise r.fail(full, "a gain matrix couples the channels; with coupling = \"diagonal\" give a number or "
                           "\"auto\" (each channel's own gain)")
    return matrix


def _weight(r: _Reader, t: dict, key: str, size: int, what: str, default):
    """A norm-optimal weight: a number > 0, a list of ``size`` numbers > 0 (the diagonal) or a positive definite
    symmetric ``size`` x ``size`` matrix."""
    value = t.get(key, default)
    full = f"law.{key}"
    if value is None:
        raise r.fail(full, "missing")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return r.number(t, key, "law", low=0.0, default=default)
    if isinstance(value, list) and len(value) == size and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in value):
        return tuple(tuple(float(value[i]) if i == j else 0.0 for j in range(size)) for i in range(size))
    matrix = _matrix(value, size, size)
    if matrix is not None:
        import numpy as np

        a = np.array(matrix)
        if np.array_equal(a, a.T) and np.all(np.linalg.eigvalsh(a) > 0):
            return matrix
    raise r.fail(full, f"expected a number > 0, a list of {size} numbers > 0 (one per {what}: the diagonal) or a "
                       f"symmetric positive definite {size} x {size} matrix, found {value!r}")


def _vector_or_scalar(r: _Reader, value, key: str, horizon: int, check) -> float | tuple[float, ...]:
    items = value if isinstance(value, list) else [value]
    if isinstance(value, list) and len(items) != horizon:
        raise r.fail(key, f"expected a number or a list of {horizon} numbers (the horizon), found {len(items)}")
    for item in items:
        if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item) or not check(item):
            raise r.fail(key, f"invalid entry {item!r}")
    return tuple(float(i) for i in items) if isinstance(value, list) else float(value)


def _observer(r: _Reader, t: dict | None, horizon: int) -> ObserverConfig | None:
    if t is None:
        return None
    if "gains" not in t:
        raise r.fail("observer.gains", "missing (observer gains k_i with |1 - k_i| < 1)")
    gains = t["gains"]
    try:
        gains = _vector_or_scalar(r, gains, "observer.gains", horizon, lambda k: abs(1.0 - k) < 1.0)
    except ScenarioError as exc:
        raise ScenarioError(f"{exc} (each gain k_i must satisfy |1 - k_i| < 1, i.e. 0 < k_i < 2)") from None
    z0 = t.get("z0", "zero")
    if isinstance(z0, list):
        z0 = _vector_or_scalar(r, z0, "observer.z0", horizon, lambda z: True)
    elif z0 not in Z0_KINDS:
        raise r.fail("observer.z0", f"expected one of {', '.join(Z0_KINDS)} or a list of {horizon} numbers, "
                                    f"found {z0!r}")
    return ObserverConfig(gains=gains, z0=z0, l=r.number(t, "l", "observer", default="auto", auto=True))


def _verify(r: _Reader, t: dict | None) -> VerifyConfig:
    if t is None:
        return VerifyConfig()
    req = t.get("require")
    if req is not None:
        if not isinstance(req, list) or not all(isinstance(x, str) for x in req):
            raise r.fail("verify.require", f"expected a list of answer names, found {req!r}")
        bad = [x for x in req if x not in VERIFY_ANSWERS]
        if bad:
            raise r.fail("verify.require", f"unknown answer {bad[0]!r}; allowed: {', '.join(VERIFY_ANSWERS)}")
        req = tuple(req)
    tolerance = r.number(t, "tolerance", "verify", low=0.0, default=VERIFY_DEFAULT_TOLERANCE)
    growth = r.number(t, "growth_bound", "verify", low=1.0, open_low=False, default=VERIFY_DEFAULT_GROWTH_BOUND)
    return VerifyConfig(require=req, tolerance=tolerance, growth_bound=growth)


def apply_overrides(data: dict, overrides: Mapping[str, object], origin: str) -> dict:
    """A copy of raw scenario data with dotted keys replaced, before validation.

    Keys are ``KEY`` (top level, e.g. ``seed``), ``SECTION.KEY`` (e.g. ``law.gamma``; a missing section
    is created) or ``SECTION.KEY.NAME`` inside a table-valued key (e.g. ``plant.start_values.x0[1]``).

    Parameters
    ----------
    data : dict
        Parsed scenario TOML.
    overrides : mapping
        Dotted key -> value (a TOML value: number, string, bool, list or table).
    origin : str
        Where the overrides come from (e.g. ``--set`` or the suite file and case), named in errors.

    Raises
    ------
    ScenarioError
        For a key the scenario format does not have.
    """
    out = copy.deepcopy(data)
    tables = sorted(k for k in _KEYS if k)
    for key, value in overrides.items():
        section, _, rest = key.partition(".")
        if not rest:
            if key not in _KEYS[""] or key in tables:
                scalars = sorted(_KEYS[""] - set(tables))
                raise ScenarioError(f"{origin}: key '{key}': not a scenario key; expected one of "
                                    f"{', '.join(scalars)} or SECTION.KEY with SECTION in {', '.join(tables)}")
            out[key] = value
            continue
        if section not in tables:
            raise ScenarioError(f"{origin}: key '{key}': unknown section '{section}'; expected one of "
                                f"{', '.join(tables)}")
        name, _, sub = rest.partition(".")
        if name not in _KEYS[section]:
            raise ScenarioError(f"{origin}: key '{key}': unknown key '{name}' in [{section}]; allowed: "
                                f"{', '.join(sorted(_KEYS[section]))}")
        table = out.setdefault(section, {})
        if not isinstance(table, dict):
            raise ScenarioError(f"{origin}: key '{key}': [{section}] is not a table in the scenario")
        if sub:
            inner = table.setdefault(name, {})
            if not isinstance(inner, dict):
                raise ScenarioError(f"{origin}: key '{key}': '{section}.{name}' is not a table")
            inner[sub] = value
        else:
            table[name] = value
    return out


def load_scenario(path: str | Path, overrides: Mapping[str, object] | None = None,
                  origin: str = "override") -> Scenario:
    """Read and validate a scenario file, optionally with some keys replaced (see :func:`apply_overrides`).

    Raises
    ------
    ScenarioError
        With the file, the key and the allowed values.
    """
    path = Path(path).resolve()
    r = _Reader(path)
    try:
        data = read_toml(path, "scenario")
    except FileFormatError as exc:
        raise ScenarioError(str(exc)) from None
    if overrides:
        data = apply_overrides(data, overrides, origin)
    r.known(data, "")
    horizon = r.integer(data, "horizon", "", 1)
    seed = r.integer(data, "seed", "", 0, default=0)
    reference = r.table(data, "reference")
    ref_kind = r.choice(reference, "kind", REFERENCE_KINDS, "reference")
    ref = ReferenceConfig(
        kind=ref_kind,
        expression=_one_or_many(r, reference, "expression") if ref_kind == "expression" else None,
        csv=r.file(reference, "csv", "reference") if ref_kind == "csv" else None,
        column=_one_or_many(r, reference, "column") if ref_kind == "csv" else None,
        **(_result_reference(r, reference) if ref_kind == "result" else {}),
    )
    for key in sorted({"file", "variable", "window", "resample"} & set(reference)):
        if ref_kind != "result":
            raise r.fail(f"reference.{key}", f"only for kind = \"result\", not {ref_kind!r}")
    dist = r.table(data, "disturbance", required=False) or {"kind": "none"}
    dist_kind = r.choice(dist, "kind", DISTURBANCE_KINDS, "disturbance")
    disturbance = DisturbanceConfig(
        kind=dist_kind, seed=r.integer(dist, "seed", "disturbance", 0, default=seed),
        csv=r.file(dist, "csv", "disturbance") if dist_kind == "csv" else None,
        column=r.string(dist, "column", "disturbance") if dist_kind == "csv" else None,
    )
    name, trials = r.string(data, "name", "", path.stem), r.integer(data, "trials", "", 1)
    plant = _plant(r, r.table(data, "plant"))
    law_table = r.table(data, "law")
    if not plant.mimo and "coupling" in law_table:
        raise r.fail("law.coupling", "only for a plant with several inputs or outputs (lists in plant.input and "
                                     "plant.output)")
    bounded = sorted(CONSTRAINT_KEYS & set(law_table))
    if plant.mimo and bounded:
        raise r.fail(f"law.{bounded[0]}", "constrained ILC (bounds) is for a plant with one input and one output")
    law = (_mimo_law(r, law_table, plant, horizon) if plant.mimo
           else _law(r, law_table, horizon, "observer" in data))
    observer = _observer(r, r.table(data, "observer", required=False), horizon)
    if law.kind == "auto" and observer is not None:
        raise r.fail("law.kind", "\"auto\" chooses among laws without the disturbance observer; give a law kind "
                                 "(p, smc, norm_optimal, ...) to use [observer], or remove [observer]")
    _check_channels(r, plant, ref, observer)
    return Scenario(
        path=str(path), name=name, description=str(data.get("description", "")), trials=trials, horizon=horizon,
        seed=seed, plant=plant, reference=ref, disturbance=disturbance, law=law, observer=observer,
        verify=_verify(r, r.table(data, "verify", required=False)),
    )


def bundled_scenarios() -> dict[str, Path]:
    """Bundled scenario files by name."""
    return {p.stem: p for p in sorted(SCENARIO_DIR.glob("*.toml"))}


def folder_name(name: str) -> str:
    """A name made safe as one folder name: no separators, no ``..``, never absolute, never hidden.

    Characters other than letters, digits, ``.``, ``_`` and ``-`` become ``_``; leading dots and dashes are
    dropped; an empty result becomes ``"scenario"``.  Default output folders (``results/<name>``) use it,
    so a scenario named ``"../../x"`` writes to ``results/x``, inside ``results/``.
    """
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name).lstrip(".-_")[:100].rstrip(".")
    return safe or "scenario"


def resolve_scenario(name_or_path: str) -> Path:
    """A scenario file path, or the bundled scenario of that name."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ScenarioError(f"{path}: scenario file not found")
        return path
    bundled = bundled_scenarios()
    if name_or_path not in bundled:
        raise ScenarioError(f"{name_or_path!r} is neither a scenario file nor a bundled scenario; bundled: "
                            + ", ".join(bundled))
    return bundled[name_or_path]
