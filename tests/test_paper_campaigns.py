"""The paper's campaigns are defined once: the bundled `paper` suite is written from the reproduction's table."""

from __future__ import annotations

import dataclasses

from smcilc.cosim.identity import campaign_identity
from smcilc.cosim.paper.campaigns import PAPER_CAMPAIGNS, PAPER_GAINS, SUITE_FILE, suite_text
from smcilc.cosim.paper.reproduce import paper_scenario
from smcilc.cosim.regress.suite import bundled_suites, load_suite


def test_the_bundled_paper_suite_is_the_generated_text():
    assert SUITE_FILE == bundled_suites()["paper"]
    assert SUITE_FILE.read_text(encoding="utf-8") == suite_text(), \
        "cosim/suites/paper.toml is stale: run `python -m smcilc.cosim.paper.campaigns`"
    changed = list(PAPER_CAMPAIGNS)
    changed[7] = dataclasses.replace(changed[7], overrides={**changed[7].overrides, "law.gamma": 198.88})
    assert suite_text(tuple(changed)) != suite_text()


def test_suite_cases_are_the_reproductions_campaigns():
    suite = load_suite(SUITE_FILE)
    assert [c.name for c in suite.cases] == [c.name for c in PAPER_CAMPAIGNS]
    assert len(PAPER_CAMPAIGNS) == 29 and len({c.name for c in PAPER_CAMPAIGNS}) == 29
    for case, campaign in zip(suite.cases, PAPER_CAMPAIGNS, strict=True):
        assert case.identity == campaign_identity(paper_scenario(campaign)), case.name
        assert case.verify == campaign.verify, case.name
    printed = {c.name: (c.overrides.get("law.gamma"), c.overrides.get("observer.l")) for c in PAPER_CAMPAIGNS}
    assert printed["gantry_disturbed_smc_paper_gains"] == (PAPER_GAINS["gantry_disturbed"]["gamma"], -1435.87)
    assert printed["injection_disturbed_smc_paper_gains_l_sign_flipped"] == (0.0188, 0.0027)
