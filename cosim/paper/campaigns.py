"""The paper's campaigns, defined once: the reproduction runs them, the bundled ``paper`` suite is written from them.

Each campaign is a bundled scenario with some keys replaced (:class:`PaperCampaign`), in the order the
reproduction (:mod:`smcilc.cosim.paper.reproduce`) runs them: per example the nominal and disturbed cases of
the proposed law, the Armstrong-type reconstruction and P-type ILC, the disturbed case without observer, the
paper's printed gains (as printed, and with l's sign made consistent with the law), Example 2's disturbed
campaigns under the other reading of upsilon, and the initial states of Fig. 10.

``cosim/suites/paper.toml`` is :func:`suite_text` (``python -m smcilc.cosim.paper.campaigns`` rewrites it; a test
keeps the two equal).  The reproduction adds what it derives at run time: the exponent alpha of the injection
example, re-derived from the printed gamma_opt (the suite keeps the bundled value), and shorter campaigns in
the fast tests.  Data only: this module imports nothing of the campaign, so reports can read it too.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

PAPER_GAINS = {
    "gantry_nominal": {"gamma": 511.78, "l": None},
    "gantry_disturbed": {"gamma": 198.87, "l": -1435.87},
    "injection_nominal": {"gamma": 0.0201, "l": None},
    "injection_disturbed": {"gamma": 0.0188, "l": -0.0027},
}
"""Gains printed in the paper (section 4); the paper does not state alpha."""
FIG10_X0 = (-60.0, -30.0, 0.0, 30.0, 60.0)
"""Fig. 10: the initial states x0 = (v, 0) of the injection-moulding example."""
EXAMPLES = ("gantry", "injection")
UPSILON_FIXED = "paper_example2_fixed_upsilon"
UPSILON_SUFFIX = {"paper_example2": "", UPSILON_FIXED: "_upsilon_fixed"}
SUITE_FILE = Path(__file__).resolve().parents[1] / "suites" / "paper.toml"


@dataclass(frozen=True)
class PaperCampaign:
    """One campaign of the paper.

    Attributes
    ----------
    name : str
        Campaign name (the reproduction's result folder, the suite's case name).
    scenario : str
        The bundled scenario it starts from.
    example : str
        ``"gantry"`` (Example 1) or ``"injection"`` (Example 2).
    overrides : dict
        Scenario keys replaced (a suite case's ``set``).
    verify : bool
        The suite verifies its gains.
    note : str
        Why the keys are replaced (a comment in the suite file).
    """

    name: str
    scenario: str
    example: str
    overrides: dict = field(default_factory=dict)
    verify: bool = True
    note: str = ""

    @property
    def own_plant(self) -> bool:
        """True when the campaign needs an FMU instance of its own (other start values than the example's)."""
        return any(key.startswith("plant.") for key in self.overrides)


def _campaigns() -> tuple[PaperCampaign, ...]:
    out: list[PaperCampaign] = []
    for example in EXAMPLES:
        laws = [PaperCampaign(f"{example}_{case}_{law}", f"{example}_{case}_{law}", example)
                for case in ("nominal", "disturbed") for law in ("smc", "armstrong", "p")]
        laws.append(PaperCampaign(f"{example}_disturbed_smc_no_observer", f"{example}_disturbed_smc_no_observer",
                                  example))
        printed = PAPER_GAINS[f"{example}_disturbed"]
        for suffix, sign in (("paper_gains", 1.0), ("paper_gains_l_sign_flipped", -1.0)):
            laws.append(PaperCampaign(f"{example}_disturbed_smc_{suffix}", f"{example}_disturbed_smc", example,
                                      {"law.gamma": printed["gamma"], "observer.l": sign * printed["l"]},
                                      note="printed in the paper, section 4"))
        out += laws
        if example == "injection":  # the other reading of upsilon: drawn once per campaign (issue 12)
            out += [PaperCampaign(c.name + UPSILON_SUFFIX[UPSILON_FIXED], c.scenario, example,
                                  {**c.overrides, "disturbance.kind": UPSILON_FIXED},
                                  note="the other reading of Example 2: upsilon drawn once per campaign")
                    for c in laws if c.name.startswith("injection_disturbed")]
            out += [PaperCampaign(f"injection_nominal_smc_x0_{v:+.0f}", "injection_nominal_smc", example,
                                  {"plant.start_values.x0[1]": v}, verify=False,
                                  note=f"Fig. 10: initial state x0 = ({v:.0f}, 0)") for v in FIG10_X0]
    return tuple(out)


PAPER_CAMPAIGNS = _campaigns()
"""Every campaign of the reproduction and the ``paper`` suite, in the reproduction's order."""

_DESCRIPTION = ("The campaigns of the paper reproduction (both examples, nominal and disturbed, printed gains, "
                "Fig. 10 x0)")
_SUITE_HEADER = """\
# GENERATED from smcilc.cosim.paper.campaigns (python -m smcilc.cosim.paper.campaigns): edit the campaigns there.
# The paper's reproduction as a regression suite: the campaigns `smcilc reproduce` runs (FMI 2.0, full
# length), each a bundled scenario with the reproduction's changes as `set` keys. Gains are verified for the
# gamma-laws. Differences from `smcilc reproduce`: the injection cases use the bundled alpha = 0.9788 (the
# reproduction re-derives alpha from the printed gamma_opt to more digits), and the printed-gain cases are
# verified against the designed optimum (their "gains used equal the optimum" check fails by construction).
name = "paper"
description = "{description}"

[tolerances]
rms_rtol = 0.02
rms_floor = 1e-9
u_rtol = 0.01
gains_rtol = 1e-3
trials_tol = 1
"""


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, float) and math.isfinite(value):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    raise TypeError(f"a paper campaign's key takes a bool, string, int or finite float, found {value!r}")


def suite_text(campaigns: tuple[PaperCampaign, ...] = PAPER_CAMPAIGNS) -> str:
    """The text of the bundled ``paper`` suite (``cosim/suites/paper.toml``) for ``campaigns``."""
    blocks = [_SUITE_HEADER.format(description=_DESCRIPTION)]
    for c in campaigns:
        lines = ([f"# {c.note}"] if c.note else []) + ["[[case]]"]
        if c.name != c.scenario:
            lines.append(f"name = {_toml_value(c.name)}")
        lines.append(f"scenario = {_toml_value(c.scenario)}")
        if c.overrides:
            table = ", ".join(f"{_toml_value(k)} = {_toml_value(v)}" for k, v in c.overrides.items())
            lines.append(f"set = {{ {table} }}")
        if c.verify:
            lines.append("verify = true")
        blocks.append("\n".join(lines) + "\n")
    return "\n".join(blocks)


if __name__ == "__main__":  # pragma: no cover - the maintainer's command that rewrites the suite file
    from smcilc.cosim.io import write_text_atomic

    write_text_atomic(SUITE_FILE, suite_text())
    print(f"wrote {SUITE_FILE}", file=sys.stderr)
