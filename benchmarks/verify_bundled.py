"""Every bundled scenario: its campaign (in this process), its certificate, the answers and the time `verify` takes.

    python benchmarks/verify_bundled.py [--json OUT.json] [NAME ...]

One row per scenario: the law, the campaign's final / initial RMS, each answer, the verdict and the seconds the
certificate took (the campaign and the report not included; issue 25 targets < 3 s per bundled scenario).
BLAS threads matter on a shared machine: compare runs with the same ``OMP_NUM_THREADS``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.scenario import bundled_scenarios, load_scenario
from smcilc.cosim.verification import verification_data
from smcilc.optim import ANSWERS, VerificationData, verify


def row(name: str) -> dict:
    """The campaign and certificate of one bundled scenario."""
    scenario = load_scenario(bundled_scenarios()[name])
    result = run_campaign(scenario, in_process=True)
    summary = result.summary
    out = {"scenario": name, "law": scenario.law.kind,
           "final_over_initial": summary["final_rms"] / summary["initial_rms"]}
    kwargs, _ = verification_data(result, Path(scenario.path))
    start = time.perf_counter()
    certificate = verify(VerificationData(**kwargs), scenario.verify.require)
    out["verify_s"] = time.perf_counter() - start
    out.update({name: certificate.answers[name]["answer"] for name in ANSWERS})
    out["passed"] = certificate.passed
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="bundled scenarios (default: all)")
    parser.add_argument("--json", metavar="OUT", help="also write the rows as JSON")
    args = parser.parse_args()
    rows = [row(name) for name in (args.names or sorted(bundled_scenarios()))]
    print("| scenario | law | final/initial | " + " | ".join(ANSWERS) + " | verdict | verify s |")
    print("|" + "---|" * (len(ANSWERS) + 5))
    for r in rows:
        print(f"| {r['scenario']} | {r['law']} | {r['final_over_initial']:.3g} | "
              + " | ".join(r[a] for a in ANSWERS) + f" | {'PASS' if r['passed'] else 'FAIL'} | {r['verify_s']:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
