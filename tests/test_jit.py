"""The numba cache key: every compiled source of every package, so no edit runs old code.

numba's own ``cache=True`` keys a function on its own file only; the compiled loop of ``twin``
calls compiled code of ``controller`` and ``hil``, so an edit there must select a fresh cache.
"""

from __future__ import annotations

import re
import shutil

from model_builder import jit

DEFINES_COMPILED = re.compile(r"^\s*@(njit|numba\.njit|jit)\b", re.MULTILINE)


def test_every_file_with_compiled_code_is_in_the_key():
    defining = {p for package in jit.PACKAGES for p in (jit.ROOT_DIR / package).rglob("*.py")
                if DEFINES_COMPILED.search(p.read_text(encoding="utf-8"))}
    assert defining and defining <= set(jit.compiled_sources())
    packages = {p.relative_to(jit.ROOT_DIR).parts[0] for p in defining}
    assert {"model_builder", "controller", "hil", "twin"} <= packages


def test_an_edit_of_a_compiled_callee_in_another_package_changes_the_key(tmp_path, monkeypatch):
    for path in jit.compiled_sources():
        copy = tmp_path / path.relative_to(jit.ROOT_DIR)
        copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, copy)
    original = jit.source_hash()
    monkeypatch.setattr(jit, "ROOT_DIR", tmp_path)
    before = jit.source_hash()
    # the key is the sources' bytes and names, not where the tree is or when it was written
    assert before == original
    path = tmp_path / "model_builder" / "kinematics.py"
    path.write_bytes(path.read_bytes())
    assert jit.source_hash() == before
    for edited in ("hil/signals.py", "controller/laws.py"):
        path = tmp_path / edited
        path.write_text(path.read_text(encoding="utf-8") + "\n# an edit\n", encoding="utf-8")
        after = jit.source_hash()
        assert after != before, edited
        before = after
