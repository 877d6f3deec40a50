"""The disk caches' keys: numba's on every compiled source of every package, the observer's
gains on every source of the models, so no edit runs old code or reads old gains.

numba's own ``cache=True`` keys a function on its own file only; the compiled loop of ``twin``
calls compiled code of ``controller`` and ``hil``, so an edit there must select a fresh cache.
"""

from __future__ import annotations

import re
import shutil

from model_builder import jit
from twin.lockstep import gains
from twin.loop.configuration import load_configuration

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


def test_an_edit_of_the_python_that_builds_the_linearised_model_changes_the_gain_key(
        tmp_path, monkeypatch):
    # The observer's gains are cached on disk under schedule_key; the model they come from is
    # built by Python that numba's key does not see (mesh.py: the lumped masses, the element
    # matrices' layout), so the gain key reads the models' sources whole.
    for path in gains.schedule_sources():
        copy = tmp_path / path.relative_to(jit.ROOT_DIR)
        copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, copy)
    configuration = load_configuration()
    args = (configuration.linkage, configuration.signals, configuration.sampling_time_s,
            configuration.observer)
    original = gains.schedule_key(*args)
    monkeypatch.setattr(gains, "ROOT_DIR", tmp_path)
    assert gains.schedule_key(*args) == original
    for edited in ("model_builder/erls/mesh.py", "model_builder/erls/statics.py",
                   "model_builder/erls_modal/basis.py"):
        path = tmp_path / edited
        text = path.read_text(encoding="utf-8")
        path.write_text(text + "\n# an edit\n", encoding="utf-8")
        assert gains.schedule_key(*args) != original, edited
        path.write_text(text, encoding="utf-8")
    assert gains.schedule_key(*args) == original
