"""Uniform meshes of the three links, shared by both engines: element counts and gauge stations."""

from __future__ import annotations

from model_builder.errors import ArgumentError

# The integrators' tolerances are relative to round-off up to this mesh; finer meshes resolve
# nothing the gauges or the modes of interest need and are refused.
MAX_ELEMENTS_PER_LINK = 64


def check_mesh(mesh, argument: str = "mesh") -> tuple[int, int, int]:
    """``mesh`` as three element counts in [1, 64] (crank, coupler, follower).

    Raises
    ------
    ArgumentError
        Naming ``argument`` and the value.
    """
    try:
        counts = tuple(int(n) for n in mesh)
    except (TypeError, ValueError):
        counts = ()
    if (len(counts) != 3 or tuple(mesh) != counts
            or not all(1 <= n <= MAX_ELEMENTS_PER_LINK for n in counts)):
        raise ArgumentError(argument, f"expected three element counts in "
                            f"[1, {MAX_ELEMENTS_PER_LINK}] (crank, coupler, follower), "
                            f"got {mesh!r}")
    return counts


def gauge_stations(n_elements: int, fraction: float) -> tuple[tuple[int, float], ...]:
    """Where a gauge at ``fraction`` of a link of ``n_elements`` equal elements reads.

    Returns ``(element, xi)`` pairs, xi in [0, 1] along the element.  A gauge on an interior node
    averages the two neighbouring elements (the curvature of cubic elements jumps at nodes).
    """
    pos = fraction * n_elements
    k = round(pos)
    if abs(pos - k) < 1e-9 and 0 < k < n_elements:
        return ((k - 1, 1.0), (k, 0.0))
    e = min(int(pos), n_elements - 1)
    return ((e, pos - e),)
