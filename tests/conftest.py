"""Shared pytest configuration: hypothesis profiles.

``ci`` (the default) keeps property tests quick on a shared two-core machine;
``dev`` searches harder. Pick one with ``HYPOTHESIS_PROFILE=dev pytest``.
"""

import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci", max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile(
    "dev", max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def no_training(monkeypatch):
    """Any attempt to build or fit a model fails the test: bad input must be refused first."""
    from earlyturn import experiments as X

    def boom(*a, **k):
        raise AssertionError("training started")

    monkeypatch.setattr(X, "_run_task", boom)
    monkeypatch.setattr(X, "make_model", boom)
