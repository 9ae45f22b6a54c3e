"""The harness's retry of a premise that a host stall broke (``hil.harness.until_premise``)."""

from __future__ import annotations

import pytest

from hil.harness import STALL_RETRIES, Broken, until_premise


def test_the_first_attempt_whose_premise_holds_gives_the_result():
    seen = []

    def attempt(i: int) -> str | Broken:
        seen.append(i)
        return Broken(f"stall {i}") if i < STALL_RETRIES - 1 else "armed"

    assert until_premise(attempt, "an armed rig") == "armed"
    assert seen == list(range(STALL_RETRIES))


def test_a_premise_broken_every_time_fails_naming_each_attempt():
    with pytest.raises(AssertionError, match=f"an armed rig held in none of {STALL_RETRIES} attempts") as err:
        until_premise(lambda i: Broken(f"node timeout {i}"), "an armed rig")
    assert all(f"node timeout {i}" in str(err.value) for i in range(STALL_RETRIES))
