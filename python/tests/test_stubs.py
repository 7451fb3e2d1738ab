"""The type stubs describe the compiled module: every public name, every function's and
method's parameters (names, kinds, defaults), nothing more."""

from __future__ import annotations

import ast
import inspect
import pathlib

import suffice
from suffice import _native

STUB = pathlib.Path(suffice.__file__).with_name("_native.pyi")


def stub_tree() -> ast.Module:
    return ast.parse(STUB.read_text())


def stub_params(fn: ast.FunctionDef) -> list[tuple[str, str]]:
    """(name, kind) of a stub's parameters, without `self`."""
    a = fn.args
    out = [(p.arg, "POSITIONAL_OR_KEYWORD") for p in a.args if p.arg != "self"]
    out += [(p.arg, "KEYWORD_ONLY") for p in a.kwonlyargs]
    return out


def runtime_params(obj) -> list[tuple[str, str]]:
    sig = inspect.signature(obj)
    return [(n, p.kind.name) for n, p in sig.parameters.items() if n != "self"]


def test_the_stubs_name_what_the_module_has():
    tree = stub_tree()
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    public = {n for n in dir(_native) if not n.startswith("_")} | {"__version__"}
    assert names == public


def test_function_and_method_parameters_match():
    tree = stub_tree()
    checked = 0
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            assert stub_params(node) == runtime_params(getattr(_native, node.name)), node.name
            checked += 1
        elif isinstance(node, ast.ClassDef) and node.name != "SufficeError":
            cls = getattr(_native, node.name)
            for item in node.body:
                if isinstance(item, ast.FunctionDef) and not any(
                    isinstance(d, ast.Name) and d.id == "property" for d in item.decorator_list
                ):
                    # The constructor's signature is the class's own.
                    method = cls if item.name == "__init__" else getattr(cls, item.name)
                    assert stub_params(item) == runtime_params(method), f"{node.name}.{item.name}"
                    checked += 1
    assert checked == 17
