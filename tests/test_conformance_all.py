"""Every registered evidence source passes the conformance kit, one test per check and source.

The names come from the entry-point group ``evidence.sources`` at collection
time, so a newly declared plugin is checked without editing this file; the
checks are :data:`evidence.testing.CHECKS`, so a test id such as
``test_registered_source[lstm-streaming_equals_batch]`` says which check of
which source failed. A source whose package fails to import fails here,
loudly; a check that does not apply to a source is reported as a skip with
its reason.
"""

from __future__ import annotations

import functools

import pytest

import evidence as ev
from evidence.testing import CHECKS, Check, check_source, source_checks

REGISTERED = sorted(ev.available_sources())


def test_the_built_in_sources_are_registered():
    assert {"function", "constant", "task_progress", "temporal_recursion", "lstm", "dtw",
            "prefix_stats", "eknn", "workflow"} <= set(REGISTERED)


@functools.lru_cache(maxsize=None)
def checks_of(name: str) -> dict[str, object]:
    """The checks of one registered source, built once per test process (they share its example output)."""
    cls = ev.get_source_class(name)  # an ImportError or PluginValidationError fails every check's test
    source, kwargs = cls.conformance_example()
    return dict(source_checks(source, **kwargs))


@pytest.mark.parametrize("name, check", [(n, c) for n in REGISTERED for c in CHECKS],
                         ids=[f"{n}-{c}" for n in REGISTERED for c in CHECKS])
def test_registered_source(name, check):
    result = checks_of(name)[check]()
    assert isinstance(result, Check) and result.name == check
    if result.status == "skipped":
        assert result.detail, f"{name}: check {check!r} skipped without a reason"
        pytest.skip(result.detail)  # reported at this line; Check.raise_for_status() would skip as well
    if check == "valid_mass":
        assert result.status == "passed", result.detail  # every other check compares with its output
    result.raise_for_status()


def test_source_checks_one_by_one_are_check_source():
    source, kwargs = ev.get_source_class("function").conformance_example()
    one_by_one = tuple(check() for _, check in source_checks(source, **kwargs))
    source, kwargs = ev.get_source_class("function").conformance_example()
    assert check_source(source, **kwargs).checks == one_by_one
    assert tuple(c.name for c in one_by_one) == CHECKS
