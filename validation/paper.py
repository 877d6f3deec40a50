"""Reference values published in [Trevisani 2003] (Tables 2 and 4), for comparisons and plots, and
the tolerances the comparison of the two engines is held to."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StepFeatures:
    """Step-response features of Table 4: +45 deg step of the crank-angle reference at 0.1 s."""

    overshoot_deg: float
    overshoot_pct: float
    settling_time_s: float      # +/- 5 % band
    rise_time_s: float          # 10-90 %
    response_time_s: float      # 50 %


# Acceptance of the engine comparison (issue 3): modes within 1 %, alpha NRMSE within 1 %,
# C1 and C3 within 5 % (the gauges see the discretisation of each engine directly).
MODE_TOLERANCE = 1e-2
ALPHA_NRMSE_TOLERANCE = 1e-2
GAUGE_NRMSE_TOLERANCE = 5e-2

# Table 2: first natural frequencies of links 1 (crank) and 3 (follower), Hz.
TABLE2_NUMERICAL_HZ = {"crank": 76.17, "follower": 36.13}
TABLE2_EXPERIMENTAL_HZ = {"crank": 75.92, "follower": 35.88}

# Table 4: major features of the closed-loop step response.
TABLE4_NUMERICAL = StepFeatures(5.78, 12.84, 0.718, 0.180, 0.122)
TABLE4_EXPERIMENTAL = StepFeatures(2.88, 6.4, 0.482, 0.186, 0.116)

# Section 5: the rig (the step experiment itself is twin.loop.experiments.PAPER_STEP).
MOTOR_TORQUE_LIMIT_NM = 11.0
SAMPLING_TIME_S = 2e-3


# How close a simulated step must come to Table 4's numerical row to count as reproducing it:
# the overshoot within 2 percentage points, the settling time within 10 %, rise and response
# within 15 % (the paper's model differs from ours in its mesh, its integrator and choices it
# does not state; docs/controller.md measures each of those at 0.1-1 pp of overshoot).
TABLE4_TOLERANCES = {"overshoot_pct": ("abs", 2.0), "settling_time_s": ("rel", 0.10),
                     "rise_time_s": ("rel", 0.15), "response_time_s": ("rel", 0.15)}


def table4_verdict(features) -> dict[str, dict]:
    """Each Table 4 feature of ``features`` against the numerical row and its tolerance."""
    out = {}
    for key, (kind, tol) in TABLE4_TOLERANCES.items():
        value, paper = getattr(features, key), getattr(TABLE4_NUMERICAL, key)
        error = abs(value - paper) if kind == "abs" else abs(value / paper - 1.0)
        out[key] = {"value": value, "table4": paper, "tolerance": tol, "kind": kind,
                    "passed": bool(error <= tol)}
    return out


def table4_rows(features: dict) -> list[tuple[str, float, float | None, float | None]]:
    """(feature name with unit, this run, Table 4 numerical, Table 4 experimental).

    ``features`` maps the names of :class:`~twin.loop.metrics.StepResponseFeatures` to values.
    """
    num, exp = TABLE4_NUMERICAL, TABLE4_EXPERIMENTAL
    f = features
    return [("overshoot (deg)", f["overshoot_deg"], num.overshoot_deg, exp.overshoot_deg),
            ("overshoot (%)", f["overshoot_pct"], num.overshoot_pct, exp.overshoot_pct),
            ("settling +-5 % (s)", f["settling_time_s"], num.settling_time_s,
             exp.settling_time_s),
            ("rise 10-90 % (s)", f["rise_time_s"], num.rise_time_s, exp.rise_time_s),
            ("response 50 % (s)", f["response_time_s"], num.response_time_s,
             exp.response_time_s),
            ("peak torque (N m)", f["peak_torque_nm"], None, None),
            ("C1 decay to 10 % (s)", f["c1_decay_s"], None, None),
            ("C3 decay to 10 % (s)", f["c3_decay_s"], None, None)]
