"""``jaxcath cohort``: the design study over several patients, serially or on a Dask cluster,
streamed into one cohort folder (:func:`~jaxcath.commands.cohort_run.run_cohort_folder`)."""

from __future__ import annotations

import argparse
import sys

from .. import runtime
from ..execute import executor_for
from ..output.staging import claim_run_folder
from ..study.cohort import cohort_summary, cohort_table, expand_patients, failed_warning, solved
from .cohort_run import run_cohort_folder
from .common import EXIT_UNTRUSTED, check_patients, config_arguments, keep_note, load, trust

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    co = sub.add_parser("cohort", help="run the design study over several patients, serially or on a Dask cluster")
    config_arguments(co)
    co.add_argument(
        "--patients",
        nargs="+",
        required=True,
        metavar="SPEC",
        help="mesh files, folders of meshes, synthaorta:PATH#N, or synthaorta:PATH (every case)",
    )
    co.add_argument(
        "--cluster",
        default="",
        metavar="local:N|tcp://HOST:PORT",
        help="run the patients as Dask tasks: local:N starts N worker processes here, tcp://HOST:PORT "
        "uses a running Dask scheduler (output.root must then be on a file system every worker sees)",
    )
    co.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = load(args)
    check_patients(args.patients)
    specs = expand_patients(args.patients)
    runtime.enable_cache()
    claimed = claim_run_folder(cfg.output.root, cfg.output.run_id, prefix="cohort-", resumable=True)
    with keep_note(claimed), claimed:
        print(f"cohort: {len(specs)} patients" + (f", resuming run {claimed.run_id}" if claimed.resumed else ""))
        # a Dask cluster starts when the first patient is submitted, and is shut down here
        with executor_for(args.cluster or "", cfg.fit.needs_x64) as executor:
            results = run_cohort_folder(cfg, specs, claimed, executor, command=args.command_line)
        folder = claimed.commit()
    t = cohort_table(results)
    warn, results = failed_warning(results), solved(results)  # cohort.on_error=skip: the others were solved
    print(f"cohort folder: {folder}")
    print("\n".join(cohort_summary(t, results)))
    untrusted = trust(results)
    if warn:
        print(f"jaxcath: warning: {warn}; exit status {EXIT_UNTRUSTED}", file=sys.stderr)
    return EXIT_UNTRUSTED if warn else untrusted
