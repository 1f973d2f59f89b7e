"""How small a parameter change does the plant fingerprint of a regression case detect, per bundled plant?

For every bundled plant and every parameter of its spec (the non-zero entries of A, Bu and C of a linear
plant, the ``[parameters]`` of a nonlinear one), the spec is changed by a relative ``delta`` (default 0.1 %),
the FMU is built from it (FMI 2.0, co-simulation, in a temporary FMU cache) and identified exactly as a
campaign of the plant's nightly scenario identifies it; the fingerprint is compared with the unchanged plant's
by :func:`smcilc.cosim.regress.fingerprint.plant_deviation` at the default ``plant_rtol``.  The share (deviation
over allowed deviation) is linear in a small change, so the smallest change detected is ``delta / share``; it
is checked by building the least sensitive parameter again at 1.25 and 0.8 times that size (detected / not).

``--campaigns`` also runs, for one actuator-like parameter per plant, the whole nightly case with the change
and reports how far the learned input and the RMS curve move against their tolerances: what the other
comparisons see of a change the fingerprint catches.

Usage::

    .venv/bin/python benchmarks/fingerprint_sensitivity.py [--delta 1e-3] [--campaigns] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import tempfile
from pathlib import Path

from smcilc.cosim.campaign import identify_plant, open_plant, run_campaign
from smcilc.cosim.io import read_toml
from smcilc.cosim.regress.compare import Tolerances, compare_input, compare_rms
from smcilc.cosim.regress.fingerprint import plant_deviation, plant_fingerprint
from smcilc.cosim.scenario import bundled_scenarios, load_scenario
from smcilc.fmus.build import build_fmu
from smcilc.fmus.spec import bundled_spec_paths, load_spec

# the nightly scenario whose identification (horizon, amplitude) each plant's fingerprint comes from
SCENARIOS = {"gantry_x": "gantry_nominal_p", "injection_molding": "injection_nominal_p",
             "positioning_stage": "stage_smc"}
ACTUATOR = {"gantry_x": "Bu[0]", "injection_molding": "Bu[0]", "positioning_stage": "mass"}


def parameters(spec_path: Path) -> list[str]:
    """Names of the changeable parameters: ``A[i][j]``, ``Bu[i]``, ``C[i]`` (non-zero) or ``[parameters]`` keys."""
    data = read_toml(spec_path, "plant spec")
    if "parameters" in data:
        return sorted(data["parameters"])
    m = data["matrices"]
    names = [f"A[{i}][{j}]" for i, row in enumerate(m["A"]) for j, v in enumerate(row) if v != 0]
    return names + [f"{key}[{i}]" for key in ("Bu", "C") for i, v in enumerate(m[key]) if v != 0]


def changed_spec(spec_path: Path, name: str, factor: float, folder: Path) -> Path:
    """A copy of the spec (and its C file) with one parameter multiplied by ``factor``."""
    import tomllib

    data = tomllib.loads(spec_path.read_text(encoding="utf-8"))
    match = re.fullmatch(r"(\w+)\[(\d+)\](?:\[(\d+)\])?", name)
    if match:
        key, i, j = match.group(1), int(match.group(2)), match.group(3)
        if j is None:
            data["matrices"][key][i] *= factor
        else:
            data["matrices"][key][i][int(j)] *= factor
    else:
        data["parameters"][name]["value"] *= factor
    folder.mkdir(parents=True, exist_ok=True)
    if "rhs_file" in data:
        (folder / data["rhs_file"]).write_text((spec_path.parent / data["rhs_file"]).read_text())
    out = folder / spec_path.name
    out.write_text(_toml(data))
    return out


def _toml(data: dict, prefix: str = "") -> str:
    """TOML text of a spec (tables of scalars, arrays, inline tables of parameters)."""
    def value(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{prefix}{k}]")
            lines += [f"{kk} = {value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def scenario_on(fmu: Path | None, plant: str):
    scenario = load_scenario(bundled_scenarios()[SCENARIOS[plant]])
    if fmu is None:
        return scenario
    return scenario.replace(plant=dataclasses.replace(scenario.plant, bundled=None, fmu=str(fmu), fmi=2))


def fingerprint_of(spec: Path, plant: str, fmu_dir: Path):
    built = build_fmu(load_spec(spec), 2, fmu_dir)
    scenario = scenario_on(Path(built.path), plant)
    with open_plant(scenario) as fmu:
        return plant_fingerprint(identify_plant(scenario, fmu)), Path(built.path)


def share(base, other, rtol: float) -> float:
    (rec_b, val_b), (rec_o, val_o) = base, other
    return plant_deviation(rec_o, val_o, rec_b, val_b, rtol)[2]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--delta", type=float, default=1e-3, help="relative parameter change (default 1e-3)")
    parser.add_argument("--campaigns", action="store_true", help="also run the nightly case of one parameter "
                                                                 "per plant with the change")
    parser.add_argument("--json", help="save the numbers")
    args = parser.parse_args(argv)
    rtol = Tolerances().plant_rtol
    out: dict = {"delta": args.delta, "plant_rtol": rtol, "plants": {}}
    with tempfile.TemporaryDirectory(prefix="smcilc-sensitivity-") as tmp:
        tmp = Path(tmp)
        for plant, spec_path in bundled_spec_paths().items():
            base, base_fmu = fingerprint_of(spec_path, plant, tmp / "fmus")
            rows = {}
            for name in parameters(spec_path):
                folder = tmp / f"{plant}-{name.replace('[', '_').replace(']', '')}"
                other, _ = fingerprint_of(changed_spec(spec_path, name, 1 + args.delta, folder), plant, tmp / "fmus")
                s = share(base, other, rtol)
                rows[name] = {"share": s, "smallest_detected": args.delta / s if s else float("inf")}
                print(f"{plant:18s} {name:10s} share at {args.delta:g}: {s:10.4g}   smallest change detected "
                      f"{rows[name]['smallest_detected']:.3g}", flush=True)
            worst = max(rows, key=lambda n: rows[n]["smallest_detected"])
            d = rows[worst]["smallest_detected"]
            check = {}
            for factor in (1.25, 0.8):
                folder = tmp / f"{plant}-check-{factor}"
                other, _ = fingerprint_of(changed_spec(spec_path, worst, 1 + factor * d, folder), plant, tmp / "fmus")
                check[factor] = share(base, other, rtol)
            out["plants"][plant] = {"scenario": SCENARIOS[plant], "structure": base[0]["structure"],
                                    "parameters": rows, "least_sensitive": worst, "smallest_detected": d,
                                    "check_share_at_1.25x": check[1.25], "check_share_at_0.8x": check[0.8]}
            print(f"{plant}: least sensitive {worst}: detected from a change of {d:.3g} "
                  f"(share {check[1.25]:.3g} at 1.25x, {check[0.8]:.3g} at 0.8x)", flush=True)
            if args.campaigns:
                name = ACTUATOR[plant]
                changed_fmu = build_fmu(load_spec(changed_spec(spec_path, name, 1 + args.delta,
                                                               tmp / f"{plant}-campaign")), 2, tmp / "fmus").path
                runs = [run_campaign(scenario_on(f, plant), keep_signals=True) for f in (base_fmu, Path(changed_fmu))]
                tol = Tolerances()
                u = compare_input(runs[1].signals["u"][-1], runs[0].signals["u"][-1], tol)
                rms = compare_rms(runs[1].metrics["rms"], runs[0].metrics["rms"], tol)
                out["plants"][plant]["campaign"] = {"parameter": name, "learned_input_share": u.share,
                                                    "rms_share": rms.share, "rms_passed": rms.passed,
                                                    "input_passed": u.passed}
                print(f"{plant}: {name} x (1 + {args.delta:g}) in {SCENARIOS[plant]}: learned input {u.detail}; "
                      f"rms tube {'passes' if rms.passed else 'fails'} (share {rms.share:.3g})", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
