"""``twin bench --campaign``: the fault campaign of issue 21 (``benchmarks/fault_campaign.py``
with its defaults): drawn rigs, every README fault at random times and sizes, the monitor on the
uncalibrated and the commissioned spec, on an embedded Dask cluster; results kept in
``runs/campaign`` (a stopped campaign resumes), the tables printed."""

from __future__ import annotations

import argparse
from pathlib import Path

from twin.cli.common import EXIT_INTERRUPTED, EXIT_OK, Console, stop_on_sigint

FOLDER = Path("runs/campaign")
PROFILES, QUICK_PROFILES = 20, 2
SEED = 21


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--campaign", action="store_true",
                   help="the fault campaign instead: 20 drawn rigs (2 with --quick), each "
                        "commissioned, with every README fault, on an embedded Dask cluster "
                        "(an hour or more on two cores; results kept in runs/campaign, a "
                        "stopped campaign resumes)")


def run(args: argparse.Namespace, configuration, console: Console) -> int:
    from hil.rig_profile import load_rig_profile
    from twin.studies.runner import study_client
    from validation.fault_campaign import markdown, profile_campaign, stored_campaign, summarise
    FOLDER.mkdir(parents=True, exist_ok=True)
    n = QUICK_PROFILES if args.quick else PROFILES
    nominal_s = 20.0 if args.quick else 60.0
    with stop_on_sigint() as stop, study_client(None, None) as client:
        results = stored_campaign(FOLDER, profile_campaign, n, SEED, client, configuration,
                                  load_rig_profile(), nominal_s, 20.0, progress=console.note,
                                  stop=stop)
    summary = summarise(results)
    if args.json:
        console.emit_json(summary)
    else:
        print(markdown(summary))
    return EXIT_INTERRUPTED if len(results) < n else EXIT_OK
