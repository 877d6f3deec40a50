"""Compiled code without stale machine code: numba's cache keyed on every compiled source.

numba's ``cache=True`` keys a function's cached machine code on its own file only: a cached
function that calls a compiled function of *another* file keeps running the old callee after
that file is edited (measured here: stale results, no error).  This module therefore puts the
whole cache in a directory named by a hash of every source file that defines compiled code
(any module of the project's packages -- :data:`PACKAGES`, wherever compiled code calls compiled
code across them -- that imports :data:`njit` from here), and of the versions of Python,
numba, llvmlite and numpy.  Editing any compiled source, or upgrading, selects a fresh directory.

Every compiled module imports :data:`njit` from here (``from model_builder.jit import njit``,
alone or with other names) *before* it defines a
function, so the cache directory is set before the first compile.  The root of the caches is
``$NUMBA_CACHE_ROOT`` if set, else ``$XDG_CACHE_HOME/flexible-four-bar-twin/numba`` (default
``~/.cache/...``); the newest few directories are kept.

Importing this module does not import numba: the key takes the toolchain's versions from the
installed packages' metadata, and numba reads the cache directory from the environment when it
is first imported -- by the first use of :data:`njit`.  So a command line can ask
:func:`cache_is_cold` (to announce a long first compile) at the cost of reading the sources.
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
import shutil
import sys
from importlib.metadata import version
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
ROOT_DIR = PACKAGE_DIR.parent
PACKAGES = ("model_builder", "controller", "hil", "twin", "validation")
"""The project's packages, searched for compiled sources (the compiled loop of ``twin`` calls
the compiled laws of ``controller`` and the signal chain of ``hil``)."""
# A module that imports njit from here, alone or with other names of this module.
_MARKER = re.compile(r"^from model_builder\.jit import [^\n]*\bnjit\b", re.MULTILINE)
_KEEP = 6


def compiled_sources() -> list[Path]:
    """The project's source files that define compiled code (they import :data:`njit`)."""
    return sorted(p for package in PACKAGES for p in (ROOT_DIR / package).rglob("*.py")
                  if p.name != "jit.py" and _MARKER.search(p.read_text(encoding="utf-8")))


def source_hash() -> str:
    """Hash of every compiled source's bytes and of the toolchain's versions (16 hex digits)."""
    h = hashlib.sha256()
    for part in (sys.version, version("numba"), version("llvmlite"), version("numpy")):
        h.update(part.encode())
    for path in compiled_sources():
        h.update(str(path.relative_to(ROOT_DIR)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_root() -> Path:
    """Where the hash-named cache directories live."""
    if os.environ.get("NUMBA_CACHE_ROOT"):
        return Path(os.environ["NUMBA_CACHE_ROOT"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "flexible-four-bar-twin" / "numba"


def _select_cache_dir() -> Path:
    directory = cache_root() / source_hash()
    directory.mkdir(parents=True, exist_ok=True)
    os.utime(directory)
    others = sorted((p for p in directory.parent.iterdir() if p.is_dir() and p != directory),
                    key=lambda p: p.stat().st_mtime, reverse=True)
    for old in others[_KEEP - 1:]:
        shutil.rmtree(old, ignore_errors=True)
    # numba reads NUMBA_CACHE_DIR from the environment when it is imported and again when it
    # compiles; a numba imported before this module has its configuration set too.
    os.environ["NUMBA_CACHE_DIR"] = str(directory)
    if "numba" in sys.modules:
        sys.modules["numba"].config.CACHE_DIR = str(directory)
    return directory


CACHE_DIR = _select_cache_dir()


def cache_is_cold() -> bool:
    """True when no compiled function has been cached yet for the current sources."""
    return not any(CACHE_DIR.rglob("*.nbi"))


@functools.cache
def _njit():
    import numba
    return functools.partial(numba.njit, cache=True)


def __getattr__(name: str):
    """:data:`njit` -- ``numba.njit(cache=True)``, with the cache in :data:`CACHE_DIR` --
    imports numba when a compiled module first asks for it."""
    if name == "njit":
        return _njit()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
