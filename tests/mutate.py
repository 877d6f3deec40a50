"""``make mutate``: the named mutants of ``tests/mutants.toml`` against the tests they name.

Each mutant is one textual edit of one source file (``find`` -> ``replace``) with the physical
effect it has and the tests that must fail on it.  The script copies the packages and the tests
into a scratch folder once, runs every named test there on the unmutated code (they must pass),
then for each mutant applies the edit, runs its tests (``pytest -x``: the first failure kills
it), and restores the file.  The working tree is never edited, so an interrupted run leaves no
mutant behind.

A mutant follows the code or fails loudly: its ``find`` text must occur exactly once in its
file, else the run stops naming it ("target gone") before anything runs.  A mutant that
survives is reported, and fails the run, unless it carries ``equivalent = "why"``
(docs/testing.md lists them); an ``equivalent`` mutant that is killed fails the run too (the
note is wrong).

Why named mutants and not a tool (mutmut): the ERLS equations, the controller laws and the
signal chain are numba-compiled functions.  mutmut 3 switches mutants inside one process through
Python trampolines, which numba cannot compile and which it does not put on decorated functions
at all; a tool that writes each mutant to disk works, but each mutant of a compiled file moves
the numba cache key (``model_builder.jit``) and pays a cold compile of what its tests call
(docs/testing.md has the measured figures), so only a few dozen chosen mutants fit in a run.

Usage: ``python tests/mutate.py [--mutants FILE] [--only NAME ...] [--list] [--timeout S]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MUTANTS_FILE = ROOT / "tests" / "mutants.toml"
COPIED = ("model_builder", "controller", "hil", "twin", "validation", "tests", "pyproject.toml")
FIELDS = {"name", "file", "find", "replace", "effect", "tests", "equivalent"}


@dataclass(frozen=True)
class Mutant:
    """One named edit of one file and the tests that must fail on it."""

    name: str
    file: str
    find: str
    replace: str
    effect: str
    tests: tuple[str, ...]
    equivalent: str = ""


@dataclass(frozen=True)
class Outcome:
    mutant: Mutant
    killed: bool
    seconds: float
    detail: str


def load_mutants(path: Path = MUTANTS_FILE) -> list[Mutant]:
    """Every mutant of ``path``, checked: known fields, unique names, target text once."""
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    mutants, problems = [], []
    for k, entry in enumerate(data.get("mutant", [])):
        unknown = set(entry) - FIELDS
        missing = {"name", "file", "find", "replace", "effect", "tests"} - set(entry)
        label = entry.get("name", f"mutant #{k + 1}")
        if unknown or missing:
            problems.append(f"{label}: unknown fields {sorted(unknown)}, missing {sorted(missing)}")
            continue
        mutant = Mutant(entry["name"], entry["file"], entry["find"], entry["replace"],
                        entry["effect"], tuple(entry["tests"]), entry.get("equivalent", ""))
        source = ROOT / mutant.file
        count = source.read_text(encoding="utf-8").count(mutant.find) if source.is_file() else 0
        if count != 1:
            problems.append(f"{mutant.name}: target gone: {mutant.find!r} occurs {count} times "
                            f"in {mutant.file} (expected once): update or drop the mutant")
        mutants.append(mutant)
    names = [m.name for m in mutants]
    problems += [f"{n}: name used twice" for n in sorted({n for n in names if names.count(n) > 1})]
    if problems:
        raise SystemExit(f"{path}:\n  " + "\n  ".join(problems))
    return mutants


def copy_tree(into: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc")
    for name in COPIED:
        source = ROOT / name
        if source.is_dir():
            shutil.copytree(source, into / name, ignore=ignore)
        else:
            shutil.copy2(source, into / name)


def run_tests(tree: Path, tests: tuple[str, ...], cache_root: Path, timeout_s: float
              ) -> tuple[int | None, str]:
    """pytest over ``tests`` in ``tree``; (exit status or None on timeout, last lines)."""
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_ROOT=str(cache_root),
               PYTHONDONTWRITEBYTECODE="1")
    command = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
               "-m", "", *tests]
    try:
        done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True,
                              timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None, f"timed out after {timeout_s:g} s"
    lines = [ln for ln in done.stdout.splitlines() if ln.strip()]
    failed = [ln for ln in lines if ln.startswith(("FAILED", "ERROR"))]
    return done.returncode, (failed or lines[-1:] or [done.stderr.strip()[-300:]])[0]


def mutate(mutant: Mutant, tree: Path, cache_root: Path, timeout_s: float) -> Outcome:
    """Apply ``mutant`` in ``tree``, run its tests, restore the file, drop its numba cache."""
    path = tree / mutant.file
    original = path.read_text(encoding="utf-8")
    caches = set(cache_root.iterdir()) if cache_root.exists() else set()
    start = time.monotonic()
    try:
        path.write_text(original.replace(mutant.find, mutant.replace, 1), encoding="utf-8")
        status, detail = run_tests(tree, mutant.tests, cache_root, timeout_s)
    finally:
        path.write_text(original, encoding="utf-8")
        for new in set(cache_root.iterdir()) - caches if cache_root.exists() else ():
            shutil.rmtree(new, ignore_errors=True)
    if status not in (None, 0, 1):
        raise SystemExit(f"{mutant.name}: pytest could not run the tests (exit {status}): "
                         f"{detail}")
    return Outcome(mutant, status != 0, time.monotonic() - start, detail)


def verdict(outcome: Outcome) -> tuple[str, bool]:
    """(what happened, whether it is as it should be)."""
    m = outcome.mutant
    if outcome.killed:
        return ("killed", not m.equivalent)
    return ("survived (equivalent)" if m.equivalent else "SURVIVED", bool(m.equivalent))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mutants", type=Path, default=MUTANTS_FILE, metavar="FILE",
                        help="the mutants' file (default: tests/mutants.toml)")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="run these mutants only")
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--timeout", type=float, default=1200.0, metavar="S",
                        help="seconds one mutant's tests may take (a hang counts as killed)")
    args = parser.parse_args(argv)
    mutants = load_mutants(args.mutants)
    if args.only:
        unknown = set(args.only) - {m.name for m in mutants}
        if unknown:
            parser.error(f"--only: no mutant named {', '.join(sorted(unknown))}")
        mutants = [m for m in mutants if m.name in args.only]
    if args.list:
        for m in mutants:
            print(f"{m.name:32s} {m.file}: {m.effect}")
        return 0
    outcomes = []
    with tempfile.TemporaryDirectory(prefix="twin-mutate-") as scratch:
        tree, cache_root = Path(scratch) / "tree", Path(scratch) / "numba"
        copy_tree(tree)
        tests = tuple(dict.fromkeys(t for m in mutants for t in m.tests))
        print(f"unmutated: {len(tests)} tests ...", file=sys.stderr, flush=True)
        status, detail = run_tests(tree, tests, cache_root, args.timeout)
        if status != 0:
            raise SystemExit(f"the named tests fail without a mutant: {detail}")
        for k, mutant in enumerate(mutants, 1):
            outcome = mutate(mutant, tree, cache_root, args.timeout)
            outcomes.append(outcome)
            print(f"[{k}/{len(mutants)}] {mutant.name}: {verdict(outcome)[0]} "
                  f"({outcome.seconds:.0f} s) {outcome.detail}", file=sys.stderr, flush=True)
    wrong = [o for o in outcomes if not verdict(o)[1]]
    for o in outcomes:
        print(f"{verdict(o)[0]:22s} {o.mutant.name:32s} {o.mutant.effect}")
    print(f"{len(outcomes)} mutants: {sum(o.killed for o in outcomes)} killed, "
          f"{sum(not o.killed for o in outcomes)} survived, {len(wrong)} not as declared")
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
