"""The plugin registry: entry points found through a faked importlib.metadata, lazy, validated."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
import types

import pytest

import evidence as ev
from evidence import _registry
from evidence.exceptions import PluginValidationError, SourceNotFoundError
from evidence.sources import ConstantSource, EvidenceSource


class FakeDist:
    def __init__(self, name: str) -> None:
        self.name = name


class FakeEntryPoint:
    """What importlib.metadata.EntryPoint offers the registry: name, value, group, dist, load()."""

    def __init__(self, name: str, value: str, dist: str | None = "thirdparty") -> None:
        self.name, self.value, self.group = name, value, _registry.GROUP
        self.dist = None if dist is None else FakeDist(dist)
        self.loads = 0

    def load(self):
        self.loads += 1
        module, _, attr = self.value.partition(":")
        obj = importlib.import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
        return obj


class GoodSource(EvidenceSource):
    def __init__(self, name: str = "good", frame=None) -> None:
        self.name, self.frame = name, frame

    def evaluate(self, x, *, mask=None, state=None):  # pragma: no cover - never run here
        raise NotImplementedError


class NoEvaluate(EvidenceSource):
    streaming = True


class BadAbility(GoodSource):
    streaming = "yes"


@pytest.fixture
def fake_plugins(monkeypatch):
    """Install a fake package and fake entry points; restore everything afterwards."""
    mod = types.ModuleType("fake_plugin_pkg")
    mod.GoodSource, mod.NoEvaluate, mod.BadAbility = GoodSource, NoEvaluate, BadAbility
    monkeypatch.setitem(sys.modules, "fake_plugin_pkg", mod)
    eps = [FakeEntryPoint("good", "fake_plugin_pkg:GoodSource"),
           FakeEntryPoint("incomplete", "fake_plugin_pkg:NoEvaluate"),
           FakeEntryPoint("silly", "fake_plugin_pkg:BadAbility"),
           FakeEntryPoint("broken", "fake_plugin_pkg_missing.module:Thing", dist="brokendist"),
           FakeEntryPoint("good", "fake_plugin_pkg:GoodSource"),   # same declaration seen twice
           FakeEntryPoint("twice", "fake_plugin_pkg:GoodSource", dist="one"),
           FakeEntryPoint("twice", "fake_plugin_pkg:BadAbility", dist="two"),
           FakeEntryPoint("nothing", "fake_plugin_pkg:Missing")]

    def entry_points(**kw):
        assert kw == {"group": "evidence.sources"}
        return list(eps)

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    monkeypatch.setattr(_registry, "_RUNTIME", {})
    return eps


def test_listing_names_the_distribution_and_imports_nothing(fake_plugins, monkeypatch):
    monkeypatch.delitem(sys.modules, "fake_plugin_pkg")
    srcs = ev.available_sources()
    assert list(srcs) == sorted(srcs)
    assert srcs["good"].target == "fake_plugin_pkg:GoodSource"
    assert srcs["good"].distribution == "thirdparty"
    assert srcs["broken"].distribution == "brokendist"
    assert "fake_plugin_pkg" not in sys.modules
    assert all(ep.loads == 0 for ep in fake_plugins)
    assert "SourceInfo('good' -> 'fake_plugin_pkg:GoodSource' from 'thirdparty')" == repr(srcs["good"])


def test_load_source_builds_with_params(fake_plugins):
    src = ev.load_source("good", name="mine")
    assert isinstance(src, GoodSource) and src.name == "mine"
    assert fake_plugins[0].loads == 1


def test_missing_evaluate_is_refused_naming_plugin_and_what(fake_plugins):
    with pytest.raises(PluginValidationError) as info:
        ev.load_source("incomplete")
    msg = str(info.value)
    assert info.value.plugin == "incomplete"
    assert "plugin 'incomplete'" in msg and "does not implement evaluate" in msg
    assert "does not implement step()" in msg and "does not implement reset()" in msg


def test_non_bool_ability_is_refused(fake_plugins):
    with pytest.raises(PluginValidationError, match="'streaming' must be declared as a bool, got 'yes'"):
        ev.load_source("silly")


def test_import_failure_fails_loudly_with_a_note(fake_plugins):
    with pytest.raises(ImportError) as info:
        ev.load_source("broken")
    assert any("evidence source 'broken'" in n and "brokendist" in n for n in info.value.__notes__)


def test_ambiguous_and_dangling_names(fake_plugins):
    assert ev.available_sources()["twice"].alternatives == ("fake_plugin_pkg:BadAbility (from two)",)
    with pytest.raises(PluginValidationError, match="more than one distribution"):
        ev.load_source("twice")
    with pytest.raises(PluginValidationError, match="names nothing importable"):
        ev.load_source("nothing")


def test_unknown_name_suggests_close_matches(fake_plugins):
    with pytest.raises(SourceNotFoundError, match="Did you mean 'good'") as info:
        ev.load_source("godo")
    assert isinstance(info.value, LookupError)
    assert "Registered: broken, good" in str(info.value)


def test_register_source_validates_at_once_and_as_decorator(fake_plugins):
    with pytest.raises(PluginValidationError, match="plugin 'half'.*evaluate"):
        ev.register_source("half", NoEvaluate)
    with pytest.raises(PluginValidationError, match="must be a class"):
        ev.register_source("obj", GoodSource())

    @ev.register_source("deco")
    class Deco(GoodSource):
        pass

    assert ev.available_sources()["deco"].distribution == "<runtime>"
    assert isinstance(ev.load_source("deco"), Deco)
    with pytest.raises(PluginValidationError, match="already registered"):
        ev.register_source("good", GoodSource)
    ev.register_source("good", Deco, replace=True)
    assert type(ev.load_source("good")) is Deco
    _registry.unregister_source("deco")
    assert "deco" not in ev.available_sources()
    with pytest.raises(SourceNotFoundError):
        _registry.unregister_source("deco")


def test_register_target_string_is_checked_on_load(fake_plugins):
    ev.register_source("lazy", "fake_plugin_pkg:NoEvaluate")
    assert ev.available_sources()["lazy"].target == "fake_plugin_pkg:NoEvaluate"
    with pytest.raises(PluginValidationError, match="plugin 'lazy'"):
        ev.load_source("lazy")


def test_real_metadata_lists_the_built_in_sources():
    srcs = ev.available_sources()
    for name, target in [("function", "evidence.sources:FunctionSource"),
                         ("constant", "evidence.sources:ConstantSource"),
                         ("task_progress", "context.task_progress:TaskProgress"),
                         ("temporal_recursion", "context.recursion:TemporalRecursion")]:
        assert srcs[name].target == target and srcs[name].distribution == "earlyturn"
    f = ev.Frame(["a", "b"])
    src = ev.load_source("constant", name="c", frame=f, mass={"a": 1.0})
    assert isinstance(src, ConstantSource) and src.get_params()["name"] == "c"


def test_listing_and_loading_builtins_does_not_import_torch():
    code = ("import sys, evidence; evidence.available_sources(); evidence.load_source('task_progress'); "
            "evidence.load_source('temporal_recursion'); print('torch' in sys.modules, 'predictors' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.split() == ["False", "False"]
