"""Reference values published in [Trevisani 2003] (Tables 2 and 4), for comparisons and plots."""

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


# Table 2: first natural frequencies of links 1 (crank) and 3 (follower), Hz.
TABLE2_NUMERICAL_HZ = {"crank": 76.17, "follower": 36.13}
TABLE2_EXPERIMENTAL_HZ = {"crank": 75.92, "follower": 35.88}

# Table 4: major features of the closed-loop step response.
TABLE4_NUMERICAL = StepFeatures(5.78, 12.84, 0.718, 0.180, 0.122)
TABLE4_EXPERIMENTAL = StepFeatures(2.88, 6.4, 0.482, 0.186, 0.116)

# Section 5: the experiment and the rig.
STEP_AMPLITUDE_DEG = 45.0
STEP_TIME_S = 0.1
STEP_DURATION_S = 1.5
MOTOR_TORQUE_LIMIT_NM = 11.0
SAMPLING_TIME_S = 2e-3
