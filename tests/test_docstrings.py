"""One docstring convention, checked: every public module, class and function says what it is."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import controllers
import quadsim


def _modules():
    for package in (quadsim, controllers):
        yield package.__name__
        for info in pkgutil.walk_packages(package.__path__, prefix=f"{package.__name__}."):
            if not info.name.endswith("__main__"):  # importing it would run the command
                yield info.name


# Methods of the documented interfaces (Controller, Plant, Sink in quadsim.runner/plants; the
# subcommand modules' register/run): their meaning is stated once, on the interface.
INTERFACE_METHODS = {"reset", "step", "config", "state", "applied", "fault", "trace",
                     "begin", "record", "end", "register", "run"}


@pytest.mark.parametrize("name", sorted(_modules()))
def test_public_api_is_documented(name):
    module = importlib.import_module(name)
    assert inspect.getdoc(module), f"module {name} has no docstring"
    missing = []
    for attr, obj in vars(module).items():
        if attr.startswith("_") or attr in INTERFACE_METHODS or getattr(obj, "__module__", None) != name:
            continue
        if inspect.isclass(obj) or inspect.isfunction(obj):
            if not inspect.getdoc(obj):
                missing.append(attr)
            if inspect.isclass(obj):
                missing += [f"{attr}.{m}" for m, f in vars(obj).items()
                            if not m.startswith("_") and m not in INTERFACE_METHODS
                            and inspect.isfunction(f) and not inspect.getdoc(f)]
    assert not missing, f"{name}: undocumented public names {missing}"
