"""The optional-engine policy of tests/conftest.py: skip on a developer's machine, fail in CI."""

from __future__ import annotations

import pytest

from tests.conftest import REQUIRE_EXTRAS_ENV, require_extra, require_program

MISSING = "hmhs_no_such_module_for_the_policy_test"


def test_missing_extra_skips_without_the_ci_flag(monkeypatch):
    monkeypatch.delenv(REQUIRE_EXTRAS_ENV, raising=False)
    with pytest.raises(pytest.skip.Exception, match=r"pip install -e '\.\[sumo\]'"):
        require_extra(MISSING, extra="sumo")


def test_missing_extra_fails_in_ci(monkeypatch):
    monkeypatch.setenv(REQUIRE_EXTRAS_ENV, "1")
    with pytest.raises(pytest.fail.Exception, match=REQUIRE_EXTRAS_ENV):
        require_extra(MISSING, extra="gym")


def test_missing_program_fails_in_ci(monkeypatch):
    monkeypatch.setenv(REQUIRE_EXTRAS_ENV, "1")
    with pytest.raises(pytest.fail.Exception, match="apt-get install"):
        require_program("hmhs-no-such-program", hint="apt-get install nothing")


def test_present_extra_is_returned(monkeypatch):
    monkeypatch.setenv(REQUIRE_EXTRAS_ENV, "1")
    assert require_extra("json", extra="none").dumps([1]) == "[1]"
    with pytest.raises(pytest.fail.Exception, match="< 999"):
        require_extra("numpy", extra="none", minversion="999")
