"""Draw docs/img/layers.png: the project's layers and the imports between them, from the code.

Run: ``.venv/bin/python docs/layers.py``.  The import graph is read with grimp (the library
behind import-linter); each arrow is labelled with the number of module-to-module imports.
"""

from __future__ import annotations

from pathlib import Path

import grimp
from matplotlib.figure import Figure

LAYERS = ("twin.cli", "validation", "twin.calibration", "twin.studies", "twin.logs", "twin.view",
          "twin.fmu", "twin.lockstep", "twin.loop", "hil", "controller", "model_builder")
ROLES = {"twin.cli": "the command line, one module per command",
         "validation": "pure functions over records: features, spectra, comparisons, reports",
         "twin.calibration": "fits of the twin to a rig's logs",
         "twin.studies": "sweeps and robust tuning on Dask",
         "twin.logs": "the MCAP log and its Foxglove live stream, reader, replay, rerun",
         "twin.view": "poses, meshcat drawing, live view and HTML replay with a timeline, server",
         "twin.fmu": "the FMU export and what runs inside it (beside lockstep: neither "
                     "imports the other)",
         "twin.lockstep": "observer twin, gains, divergence monitor, the rig run",
         "twin.loop": "configuration, the one 2 ms loop, experiments, metrics",
         "hil": "the rig's side of the wire: signal chain, protocol, adapter, emulator",
         "controller": "the paper's control scheme, in encoder sectors",
         "model_builder": "spec, kinematics, the ERLS and Exudyn engines"}


def layer_of(module: str) -> str | None:
    for layer in LAYERS:
        if module == layer or module.startswith(layer + "."):
            return layer
    return None


def layer_imports() -> dict[tuple[str, str], int]:
    graph = grimp.build_graph("model_builder", "controller", "hil", "twin", "validation")
    counts: dict[tuple[str, str], int] = {}
    for importer in graph.modules:
        for imported in graph.find_modules_directly_imported_by(importer):
            a, b = layer_of(importer), layer_of(imported)
            if a and b and a != b:
                counts[a, b] = counts.get((a, b), 0) + 1
    return counts


def draw(path: Path) -> Path:
    counts = layer_imports()
    fig = Figure(figsize=(10, 11))
    ax = fig.subplots()
    ax.set_xlim(0, 10)
    ax.set_ylim(-0.5, len(LAYERS) * 1.2)
    ax.axis("off")
    y = {name: (len(LAYERS) - 1 - k) * 1.2 + 0.3 for k, name in enumerate(LAYERS)}
    for name in LAYERS:
        ax.add_patch(_box(ax, 0.5, y[name] - 0.3, 5.0, 0.6))
        ax.text(3.0, y[name] + 0.08, name, ha="center", va="center", fontsize=12,
                family="monospace", weight="bold")
        ax.text(3.0, y[name] - 0.15, ROLES[name], ha="center", va="center", fontsize=7)
    for (a, b), n in counts.items():
        skip = LAYERS.index(b) - LAYERS.index(a)
        upward = skip < 0
        x = 5.8 + 0.35 * (abs(skip) - 1) + 0.06 * LAYERS.index(a)
        start, end = y[a] + (0.3 if upward else -0.3), y[b] + (-0.3 if upward else 0.3)
        ax.plot([5.5, x], [start + (0.25 if not upward else -0.25)] * 2, color="0.6", lw=0.6)
        ax.annotate("", xy=(x, end), xytext=(x, start + (0.25 if not upward else -0.25)),
                    arrowprops={"arrowstyle": "->", "color": "red" if upward else "tab:blue",
                                "lw": 1.1})
        ax.text(x + 0.05, start + 0.02, f"{n}", fontsize=7, color="0.25")
    ax.set_title("Layers: each arrow is imports from one layer into a lower one (count of "
                 "module imports)\nred would be an import upwards (none: checked by "
                 "lint-imports in make test)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _box(ax, x, y, w, h):
    from matplotlib.patches import FancyBboxPatch
    return FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02", fc="#eef3fb", ec="0.3")


if __name__ == "__main__":
    print(draw(Path(__file__).parent / "img" / "layers.png"))
