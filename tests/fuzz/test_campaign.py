"""A fast, seeded subset of the attack campaign (`tests.fuzz.campaign`): every K-th light attack,
chosen by the CRC-32 of its id (the same ones on every run), each in its own forked process under
its deadline. At least 99 % must be handled well (the library's own error, a command's one-line
refusal, or a result checked against a reference), and none may lose a file, hang or crash; the
attacks whose defects are known to live in code owned elsewhere (`campaign.KNOWN_OPEN`, each with
its file) are left out of these assertions (the full campaign counts them).

The whole campaign (a few minutes on 2 cores) is ``.venv/bin/python -m tests.fuzz.campaign --json OUT``;
docs/hardening.md describes it.
"""

from __future__ import annotations

import os
import sys

import pytest

from tests.fuzz import campaign

# Every K-th light attack: about 1/K of the campaign, well under a minute on 2 cores.
K = int(os.environ.get("ESTIM_CAMPAIGN_EVERY", "20"))
NEVER = {"data-loss", "hang", "crash", "harness"}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    if not hasattr(os, "fork") or sys.platform == "darwin":
        pytest.skip("the campaign forks one process per attack (Linux)")
    mp = pytest.MonkeyPatch()
    mp.setenv("XDG_CONFIG_HOME", str(tmp_path_factory.mktemp("xdg")))   # the rerun CLI writes its config there
    try:
        campaign._import_everything()
        attacks = campaign.select(campaign.build(), quick=K)
        assert len(attacks) >= 100, f"the subset holds only {len(attacks)} attacks"
        yield campaign.run_attacks(attacks, jobs=2, progress=False)
    finally:
        campaign.remove_fixtures()
        mp.undo()


def test_the_subset_covers_every_group(results):
    groups = {r["group"] for r in results}
    assert {"api", "data", "feature", "files", "writes", "cli", "objects"} <= groups, groups


def _guarded(results):
    """The results but those of the defects known to live in code owned elsewhere (`KNOWN_OPEN`)."""
    return [r for r in results if campaign.known_open(r["id"]) is None]


def test_at_least_99_percent_are_handled_well(results):
    report = campaign.summarise(_guarded(results))
    shown = "\n".join(f"  {r['id']}: {r['kind']}: {r['detail'][:200]}" for r in report["bad_cases"])
    assert report["well_fraction"] >= 0.99, f"{report['bad']} of {report['attacks']} bad:\n{shown}"


def test_no_attack_loses_a_file_hangs_or_crashes(results):
    worst = [r for r in _guarded(results) if r["kind"] in NEVER]
    assert not worst, "\n".join(f"{r['id']}: {r['kind']}: {r['detail'][:300]}" for r in worst)
