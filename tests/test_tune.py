"""Robust gain tuning: the verdict on a design, the CMA-ES loop, tuning files, and (slow) the
whole ``twin tune`` from the paper's gains, re-checked on Exudyn."""

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from model_builder.errors import SpecError
from twin.cli import main
from twin.loop.configuration import load_configuration
from twin.studies.document import configuration_from_text
from twin.studies.tune_file import Constraints, load_tune
from twin.studies.tune_run import tuned_spec_text
from twin.studies.tuning import INFEASIBLE_S, judge, reflect, tune

REPO = Path(__file__).resolve().parents[1]
ROBUST = REPO / "studies" / "robust-gains.toml"
PAPER = load_configuration().controller


def row(settling=0.3, overshoot=5.0, demand=8.0, status="ok", limit_cycle=False):
    return {"status": status, "settling_time_s": settling, "overshoot_pct": overshoot,
            "peak_torque_nm": min(demand, 10.99), "peak_demand_nm": demand,
            "limit_cycle": limit_cycle}


# --- the verdict --------------------------------------------------------------------------------

def test_a_feasible_design_scores_its_worst_settling_time():
    v = judge([row(0.3), row(0.45), row(0.2)], 3, 15.0, 11.0)
    assert v.feasible and v.score == 0.45 and v.worst_overshoot_pct == 5.0


@pytest.mark.parametrize("bad", [row(overshoot=15.0), row(overshoot=16.0), row(demand=11.0),
                                 row(settling=math.nan), row(limit_cycle=True),
                                 row(status="failed")])
def test_any_violation_on_any_plant_scores_above_every_feasible_design(bad):
    v = judge([row(0.2), bad], 2, 15.0, 11.0)
    assert not v.feasible and v.score > INFEASIBLE_S > 1.5


def test_infeasible_designs_are_ranked_by_how_far_they_miss():
    near = judge([row(overshoot=15.5)], 1, 15.0, 11.0)
    far = judge([row(overshoot=30.0)], 1, 15.0, 11.0)
    missing = judge([], 1, 15.0, 11.0)
    assert near.score < far.score and missing.violation == 1.0


def test_the_design_margin_tightens_only_the_optimisers_overshoot_limit():
    c = Constraints(15.0, 11.0, 1.0)
    assert c.design_overshoot_pct == 14.0
    assert not judge([row(overshoot=14.5)], 1, c.design_overshoot_pct, 11.0).feasible
    assert judge([row(overshoot=14.5)], 1, c.max_overshoot_pct, 11.0).feasible


def test_reflect_folds_any_coordinate_into_the_unit_box():
    x = np.array([-1.7, -0.2, 0.0, 0.3, 1.0, 1.25, 2.6, 7.0])
    np.testing.assert_allclose(reflect(x), [0.3, 0.2, 0.0, 0.3, 1.0, 0.75, 0.6, 1.0])


# --- the search ---------------------------------------------------------------------------------

def test_cma_es_finds_the_best_design_of_a_known_landscape_never_worse_than_the_start():
    """A stand-in evaluator: settling = 0.2 + (Kp - 900e-6)^2 scaled, overshoot above 15 % for
    Kd below 100e-6 on the second plant; the search must end near Kp = 900e-6, feasible."""
    problem = load_tune(ROBUST)

    def evaluate(designs):
        out = []
        for g in designs:
            kp, kd = g["controller.kp_nm_per_sector"], g["controller.kd_nm_s_per_sector"]
            settling = 0.2 + ((kp - 900e-6) / 300e-6) ** 2 + ((kd - 250e-6) / 300e-6) ** 2
            out.append([row(settling), row(settling, overshoot=20.0 if kd < 100e-6 else 5.0)]
                       + [row(settling)] * (len(problem.plants) - 2))
        return out

    result = tune(problem, evaluate)
    best = result.best
    assert best.verdict.feasible and best.verdict.score <= result.start.verdict.score
    assert best.gains["controller.kp_nm_per_sector"] == pytest.approx(900e-6, rel=0.15)
    assert 1 <= result.n_generations <= problem.optimizer.max_generations
    assert len(result.candidates) == 1 + result.n_generations * problem.optimizer.population
    gains = [c.gains for c in result.candidates]
    for gain in problem.gains:
        assert all(gain.low <= g[gain.path] <= gain.high for g in gains)


# --- tuning files -------------------------------------------------------------------------------

def test_the_robust_gains_file_starts_from_the_papers_gains():
    problem = load_tune(ROBUST)
    assert problem.start == {"controller.kp_nm_per_sector": PAPER.kp_nm_per_sector,
                             "controller.kd_nm_s_per_sector": PAPER.kd_nm_s_per_sector,
                             "controller.kc3_nm2": PAPER.kc3_nm2}
    assert len(problem.plants) == 6 and problem.plants[0] == {}
    assert problem.plants[1] != problem.plants[2]
    assert problem.plants == load_tune(ROBUST).plants               # seeded


@pytest.mark.parametrize("change, match", [
    (("kc3_nm2 = [0.0, 150.0]", "kq_nm = [0.0, 1.0]"), r"gains\.kq_nm': unknown field"),
    (("kp_nm_per_sector = [240e-6, 1200e-6]", "kp_nm_per_sector = [600e-6, 1200e-6]"),
     r"hold the spec's value 0\.00048"),
    (("engine = \"erls\"", "engine = \"erls\"\nkind = \"modes\""), r"expected \"step\""),
    (("overshoot_margin_pct = 1.0", "overshoot_margin_pct = 20.0"),
     r"expected less than max_overshoot_pct"),
    (('"joints.mass_c_kg"', '"joints.mass_e_kg"'), r"no 'mass_e_kg' in joints"),
])
def test_a_bad_tuning_file_is_refused_naming_the_field(tmp_path, change, match):
    text = ROBUST.read_text()
    assert change[0] in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(*change))
    with pytest.raises(SpecError, match=match):
        load_tune(path)


def test_the_tuned_spec_is_the_base_spec_with_only_the_tuned_gains_changed():
    problem = load_tune(ROBUST)
    gains = {"controller.kp_nm_per_sector": 700e-6, "controller.kd_nm_s_per_sector": 3e-4,
             "controller.kc3_nm2": 40.0}
    tuned = configuration_from_text(tuned_spec_text(problem, gains, "a note"))
    base = load_configuration()
    assert tuned.linkage == replace(base.linkage, source=tuned.linkage.source)
    assert (tuned.controller.kp_nm_per_sector, tuned.controller.kd_nm_s_per_sector,
            tuned.controller.kc3_nm2) == (700e-6, 3e-4, 40.0)
    assert tuned.controller.ki_nm_per_sector_s == base.controller.ki_nm_per_sector_s
    assert tuned.signals == replace(base.signals, source=tuned.signals.source)


# --- the whole command (slow: ~500 ERLS runs and 2 Exudyn runs) ---------------------------------

@pytest.mark.slow
def test_twin_tune_from_the_papers_gains_beats_them_within_the_constraints(tmp_path, capsys):
    out = tmp_path / "tuned"
    assert main(["tune", str(ROBUST), "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    erls, exudyn = s["erls"], s["exudyn"]
    assert erls["tuned"]["meets_constraints"] and exudyn["tuned"]["meets_constraints"]
    for block in (erls["tuned"], exudyn["tuned"]):
        assert max(block["overshoot_pct"]) < 15.0
        assert block["worst_peak_demand_nm"] < 11.0 and not block["limit_cycle"]
    assert erls["tuned"]["worst_settling_time_s"] < erls["start"]["worst_settling_time_s"]
    assert exudyn["tuned"]["worst_settling_time_s"] < exudyn["start"]["worst_settling_time_s"]
    tuned = configuration_from_text((out / "tuned.toml").read_text())
    assert tuned.controller.kp_nm_per_sector == s["gains"]["kp_nm_per_sector"]["tuned"]
    assert (out / "convergence.png").is_file() and (out / "evaluations.parquet").is_file()
