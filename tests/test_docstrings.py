"""The documentation is part of the interface: every public function and class says what it does,
and a numpydoc ``Parameters`` section names exactly the arguments the signature has."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re

import pytest

PACKAGES = ("companion", "eigenquad", "eigenquad_core", "mixer", "sitl_plant")


def _modules():
    for name in PACKAGES:
        package = importlib.import_module(name)
        yield package
        for info in pkgutil.iter_modules(package.__path__, f"{name}."):
            yield importlib.import_module(info.name)


MODULES = list(_modules())


def _public(module):
    for name, obj in vars(module).items():
        if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isfunction(obj) or inspect.isclass(obj):
            yield f"{module.__name__}.{name}", obj


PUBLIC = [item for m in MODULES for item in _public(m)]


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_every_module_says_what_it_is_for(module):
    assert module.__doc__ and len(module.__doc__.strip()) > 20


@pytest.mark.parametrize("name,obj", PUBLIC, ids=[n for n, _ in PUBLIC])
def test_every_public_function_and_class_has_a_docstring(name, obj):
    assert inspect.getdoc(obj), f"{name} has no docstring"


def _documented_parameters(doc: str) -> list[str] | None:
    m = re.search(r"^Parameters\n-+\n(.*?)(?:^\S.*\n-+\n|\Z)", doc, re.M | re.S)
    if not m:
        return None
    names = []
    for line in m.group(1).splitlines():
        head = re.match(r"^(\w[\w, ]*?)\s*(?::|$)", line)
        if head and not line.startswith(" "):
            names += [n.strip() for n in head.group(1).split(",")]
    return names


def _callables():
    for name, obj in PUBLIC:
        targets = [(name, obj)] if inspect.isfunction(obj) else [(name, obj)]
        if inspect.isclass(obj):
            targets += [(f"{name}.{k}", v) for k, v in vars(obj).items()
                        if inspect.isfunction(v) and not k.startswith("_")]
        yield from targets


CALLABLES = [(n, o) for n, o in _callables() if _documented_parameters(inspect.getdoc(o) or "")]


@pytest.mark.parametrize("name,obj", CALLABLES, ids=[n for n, _ in CALLABLES])
def test_documented_parameters_are_the_signatures(name, obj):
    documented = _documented_parameters(inspect.getdoc(obj))
    target = obj.__init__ if inspect.isclass(obj) else obj
    actual = [p for p in inspect.signature(target).parameters if p not in ("self", "cls")]
    assert set(documented) <= set(actual), f"{name}: documents {documented}, takes {actual}"
    missing = [p for p in actual if p not in documented and not p.startswith("_")]
    assert not missing, f"{name}: {missing} undocumented"
