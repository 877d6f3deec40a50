"""The calibration's model-form error measured on one set of rigs, checked on another.

    .venv/bin/python benchmarks/calibration_coverage.py --measure runs/me/model_error_task.jsonl
        --check runs/campaign/profile_campaign.jsonl [--json]

``--measure``: the rigs the model-form terms are fitted on (``benchmarks/fault_campaign.py
--model-error``'s results); ``--check``: rigs of another seed (a campaign's
``profile_campaign.jsonl``, or another model-error run), re-scored from their stored estimates,
statistical s.d. and truth without refitting: per parameter, the rigs whose truth lies within 2
reported s.d. -- with the forms measured (``measured``), with those of
:data:`twin.calibration.model_error.MODEL_FORM` (``carried``), and with the statistical s.d.
alone -- and, over both sets together, leave one out.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from twin.calibration.model_error import MODEL_FORM, ModelForm
from twin.loop.jsonio import dumps
from validation.model_form import coverage, forms_of, leave_one_out, model_form_table


def _results(paths: list[Path]) -> list[dict]:
    return [json.loads(line) for path in paths
            for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--measure", type=Path, nargs="+", required=True)
    p.add_argument("--check", type=Path, nargs="+", required=True)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    measured_on, checked_on = _results(args.measure), _results(args.check)
    table = model_form_table(measured_on)
    statistical = {path: ModelForm(row["kind"], 0.0) for path, row in table.items()}
    out = {"measured_on": len(measured_on), "checked_on": len(checked_on), "forms": table,
           "coverage": {"measured": coverage(checked_on, forms_of(table)),
                        "carried": coverage(checked_on, MODEL_FORM),
                        "statistical_only": coverage(checked_on, statistical)},
           "leave_one_out_all": leave_one_out(measured_on + checked_on)}
    if args.json:
        print(dumps(out, indent=1))
        return 0
    print(f"forms measured on {len(measured_on)} rigs:")
    for path, row in table.items():
        growth = (f" + {row['growth']:.3g} (Tc/0.05)^{row['exponent']:g}" if row["growth"]
                  else "")
        print(f"  {path:40s} {row['kind']:9s} {row['constant']:.3g}{growth}  (rms error "
              f"{row['error_rms']:.3g}, mean {row['error_mean']:+.3g}, statistical "
              f"{row['statistical_rms']:.3g}, n {row['n']})")
    print(f"within 2 s.d. on the {len(checked_on)} rigs checked (measured / carried / "
          "statistical only; leave one out over all):")
    cov = out["coverage"]
    for name, row in cov["measured"].items():
        loo = out["leave_one_out_all"][name]
        print(f"  {name:18s} {row['within_2_std']}/{row['of']} (largest {row['largest']:.2f}) "
              f"/ {cov['carried'][name]['within_2_std']} / "
              f"{cov['statistical_only'][name]['within_2_std']};  "
              f"{loo['within_2_std']}/{loo['of']}  beyond: "
              + ", ".join(f"rig {b['rig']} {b['error_in_std']:+.2f}" for b in row["beyond"])
              + ";  beyond, left out: " + ", ".join(
                  f"rig {b['rig']} of seed {b['seed']} {b['error_in_std']:+.2f}"
                  for b in loo["beyond"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
