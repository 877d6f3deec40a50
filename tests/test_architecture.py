"""The house rules the import graph and the compiled code must obey (docs/architecture.md)."""

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("model_builder", "controller", "hil", "twin", "validation")


def _modules():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            yield name.removesuffix(".__init__"), ast.parse(path.read_text(encoding="utf-8"))


def _project(module: str | None) -> bool:
    return module is not None and module.split(".")[0] in PACKAGES


def test_import_contracts_hold():
    """Layers model_builder <- controller <- hil <- twin <- validation <- twin.cli, and the
    model and controller free of sockets, clocks, threads and argument parsing."""
    result = subprocess.run([str(Path(sys.executable).parent / "lint-imports")], cwd=ROOT,
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-3000:]
    assert "0 broken" in result.stdout


def test_no_module_imports_a_private_name_of_another():
    offences = []
    for name, tree in _modules():
        aliases = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and _project(node.module):
                offences += [f"{name}: from {node.module} import {a.name}" for a in node.names
                             if a.name.startswith("_")]
            if isinstance(node, ast.Import):
                aliases.update({(a.asname or a.name): a.name for a in node.names
                                if _project(a.name)})
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__") and isinstance(node.value, ast.Name)
                    and node.value.id in aliases):
                offences.append(f"{name}: {node.value.id}.{node.attr}")
    assert offences == []


def test_nothing_imports_the_command_line():
    offences = []
    for name, tree in _modules():
        if name.startswith("twin.cli"):
            continue
        for node in ast.walk(tree):
            targets = ([a.name for a in node.names] if isinstance(node, ast.Import)
                       else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offences += [f"{name} imports {t}" for t in targets
                         if t == "twin.cli" or t.startswith("twin.cli.")]
    assert offences == []


@pytest.mark.slow
def test_an_edited_compiled_callee_is_never_served_stale(tmp_path):
    """numba's own cache keys a function on its file only; ours keys every compiled source.

    In a copy of the package, compute a crank-angle closure through the compiled ERLS kernels
    (the caller in erls/kernels.py, the callee in kinematics.py), then edit only the callee so it
    returns twice the angle: the caller must see the edit, with the same cache root."""
    tree = tmp_path / "tree"
    shutil.copytree(ROOT / "model_builder", tree / "model_builder",
                    ignore=shutil.ignore_patterns("__pycache__"))
    probe = ("import numpy as np\n"
             "from model_builder.spec import load_spec\n"
             "from model_builder.erls import build_erls\n"
             "from model_builder.erls.kernels import sensitivity\n"
             "a = build_erls(load_spec(), (1, 1, 1)).arrays\n"
             "print(repr(float(sensitivity(a, 0.3)[0][0])))\n")
    env = {**os.environ, "NUMBA_CACHE_ROOT": str(tmp_path / "cache"), "PYTHONPATH": str(tree)}
    env.pop("NUMBA_CACHE_DIR", None)

    def run() -> float:
        out = subprocess.run([sys.executable, "-c", probe], cwd=tree, env=env,
                             capture_output=True, text=True, check=True)
        return float(out.stdout.strip())

    assert run() == 0.3                     # theta_1 = q: the crank angle is the ERLS angle
    assert run() == 0.3                     # served from the cache
    kin = tree / "model_builder" / "kinematics.py"
    text = kin.read_text()
    edited = text.replace("return q, math.atan2(yc - yb, xc - xb)",
                          "return 2.0 * q, math.atan2(yc - yb, xc - xb)")
    assert edited != text
    kin.write_text(edited)
    assert run() == 0.6
    assert len(list((tmp_path / "cache").iterdir())) == 2    # one cache per source state


def _njit_kind(fn: ast.FunctionDef) -> str | None:
    """'inline' for ``@njit(inline="always")``, 'njit' for another ``@njit``, else None."""
    for d in fn.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        if isinstance(target, ast.Name) and target.id == "njit":
            return "inline" if isinstance(d, ast.Call) and any(
                k.arg == "inline" and getattr(k.value, "value", None) == "always"
                for k in d.keywords) else "njit"
    return None


def test_inlining_never_multiplies():
    """numba's ``inline="always"`` copies the callee's IR into every call site, transitively:
    with the whole step inlined into each of its callers a cold cache took 342 s to compile the
    product path.  So a function that inlines others is itself inlined at one site at most
    (the step exists once, in ``model_builder.erls.plant.driven``); leaves may be inlined at
    several."""
    compiled = [(name, fn) for name, tree in _modules() for fn in ast.walk(tree)
                if isinstance(fn, ast.FunctionDef) and _njit_kind(fn)]
    inline = {fn.name for _, fn in compiled if _njit_kind(fn) == "inline"}
    assert {"tick", "evaluate", "gen_alpha_step"} <= inline     # the rule has something to check

    def inlined_calls(fn):
        return [c.func.id for c in ast.walk(fn) if isinstance(c, ast.Call)
                and isinstance(c.func, ast.Name) and c.func.id in inline]

    sites = [callee for _, fn in compiled for callee in inlined_calls(fn)]
    nests = {fn.name for _, fn in compiled if fn.name in inline and inlined_calls(fn)}
    assert {f: sites.count(f) for f in nests if sites.count(f) > 1} == {}
    assert sites.count("tick") == 1
