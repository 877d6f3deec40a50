"""Tip and mid-link deflections of an ERLS state against beam theory."""

import math

import numpy as np
import pytest

from model_builder.erls import ErlsPlant
from model_builder.erls.deflections import deflection_stations, link_deflections
from model_builder.kinematics import link_angles
from model_builder.spec import load_spec


@pytest.mark.parametrize("mesh", [(2, 4, 4), (2, 3, 3)])
def test_static_bow_of_the_pinned_links_is_the_beam_formula(mesh):
    """At rest the coupler (bearings at B and C) and the follower (bearing at C, a shaft at D
    that carries no moment at rest) are pinned-pinned beams under their own weight's transverse
    component w = (m/L) g cos(theta): the midpoint sits 5 w L^4 / (384 EJ) off the chord and
    the far end w L^4 / (24 EJ) off the tangent at the first end (the end slope of a simply
    supported beam, w L^3 / 24 EJ, times L), both towards -y local when w pulls that way.
    Cubic Hermite elements with consistent loads give the nodal values of a uniformly loaded
    beam exactly, so an even mesh (midpoint on a node) meets the formulas to round-off; with an
    odd mesh the midpoint is interpolated inside an element, and the cubic misses the quartic
    by w L_e^4 / (384 EJ) (one element's own bow, L_e = L/3: 1/81 of the link's bow)."""
    spec = load_spec()
    plant = ErlsPlant(spec, mesh)
    plant.reset(0.0)
    x, _ = plant.state
    d = link_deflections(deflection_stations(plant.model), plant.model, x)
    theta = link_angles(spec.geometry, float(x[-1]))
    g = spec.gravity_m_per_s2
    for j, link in ((1, spec.coupler), (2, spec.follower)):
        w = -link.mass_kg / link.length_m * g * math.cos(theta[j])     # along local +y
        ej, length = link.flexural_stiffness_nm2, link.length_m
        bow = 5.0 * w * length**4 / (384.0 * ej)
        tip = -w * length**4 / (24.0 * ej)
        assert d[j, 0] == pytest.approx(tip, rel=1e-8)
        n = mesh[j]
        element_bow = 0.0 if n % 2 == 0 else w * (length / n)**4 / (384.0 * ej)
        assert d[j, 1] == pytest.approx(bow - element_bow, rel=1e-8)


def test_deflections_follow_the_drawn_shape():
    """The same field drawn by the view's shape functions (model_builder.erls.shapes): the
    mid-link deflection of every link is the drawn midpoint's distance from the drawn chord,
    in a moving state (a torque pulse), on a mesh whose midpoints are nodes."""
    from model_builder.erls.shapes import link_shapes
    spec = load_spec()
    plant = ErlsPlant(spec, (2, 4, 4))
    plant.reset(0.0)
    for _ in range(20):
        plant.advance(plant.holding_torque_nm + 2.0, 2e-3)
    x, _ = plant.state
    d = link_deflections(deflection_stations(plant.model), plant.model, x)
    for link, (_, deformed) in enumerate(link_shapes(plant.model, x)):
        start, end, mid = deformed[0], deformed[-1], deformed[len(deformed) // 2]
        chord = (end - start) / np.linalg.norm(end - start)
        normal = np.array([-chord[1], chord[0]])
        # The chord of the deformed link turns by (v_end - v_start) / L from the ERLS line:
        # the distance along the rotated normal differs at second order (~1e-7 m here).
        assert d[link, 1] == pytest.approx(float((mid - start) @ normal), abs=1e-7)
    assert np.max(np.abs(d)) > 1e-5                     # the pulse did bend the links
