"""Every public function of ``reach_ros.core`` documents its parameters and its result.

As python-control's docstrings test: each module lists its public names in ``__all__``; each
function there has a numpydoc ``Parameters`` section naming every parameter (``**kwargs`` as
``**kwargs``) and a ``Returns`` section unless it returns None.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re

import pytest

import reach_ros.core

MODULES = sorted(
    m.name for m in pkgutil.walk_packages(reach_ros.core.__path__, "reach_ros.core.")
)


def _section(doc: str, title: str) -> str | None:
    match = re.search(rf"^\s*{title}\n\s*-+\n(.*?)(?=^\s*\w[\w ]*\n\s*-+\n|\Z)", doc,
                      re.S | re.M)
    return match.group(1) if match else None


def _documented_names(section: str) -> set[str]:
    names: set[str] = set()
    for line in section.splitlines():
        head = re.match(r"^\s{0,8}([*\w][\w, *\\]*?)\s*(:|$)", line)
        if head and not line.startswith(" " * 9):
            for name in head.group(1).replace("\\", "").split(","):
                names.add(name.strip())
    return names


def _public_functions():
    for name in MODULES:
        module = importlib.import_module(name)
        for attr in getattr(module, "__all__", []):
            obj = getattr(module, attr)
            if inspect.isfunction(obj) and obj.__module__ == name:
                yield f"{name}.{attr}", obj


@pytest.mark.parametrize("name", MODULES)
def test_every_core_module_declares_its_public_names(name):
    module = importlib.import_module(name)
    assert isinstance(getattr(module, "__all__", None), (list, tuple)), f"{name} has no __all__"
    for attr in module.__all__:
        assert hasattr(module, attr), f"{name}.__all__ names a missing {attr!r}"


@pytest.mark.parametrize("qualname,func", list(_public_functions()),
                         ids=[q for q, _ in _public_functions()])
def test_public_core_functions_document_every_parameter_and_the_result(qualname, func):
    doc = inspect.getdoc(func) or ""
    sig = inspect.signature(func)
    params = []
    for p in sig.parameters.values():
        if p.kind is p.VAR_KEYWORD:
            params.append(f"**{p.name}")
        elif p.kind is p.VAR_POSITIONAL:
            params.append(f"*{p.name}")
        else:
            params.append(p.name)
    if params:
        section = _section(doc, "Parameters")
        assert section is not None, f"{qualname}: no Parameters section"
        missing = [p for p in params if p not in _documented_names(section)]
        assert not missing, f"{qualname}: undocumented parameters {missing}"
    if sig.return_annotation not in (None, "None"):
        assert _section(doc, "Returns") is not None, f"{qualname}: no Returns section"
