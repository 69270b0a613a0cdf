"""``mdh report``: a self-contained HTML report of a run, or a comparison of several runs.

The work is :func:`mdh_core.show.report.write_report`.
"""

__all__ = ["add_report_parser", "cmd_report"]


def add_report_parser(subparsers):
    """Add ``mdh report`` to the CLI's subparsers (sets ``func=cmd_report``)."""
    s = subparsers.add_parser(
        "report", help="one self-contained HTML page of a run, or of several runs compared -> report.html")
    s.add_argument("results", nargs="+", metavar="RESULTS",
                   help="results folder of mdh run (one: the run's report; several: a comparison, the first "
                        "the reference); a mdh batch run output folder stands for its case folders")
    s.add_argument("--out", required=True, help="HTML file to write")
    s.add_argument("--case", default=None,
                   help="case TOML of a single run (default: the case its summary.json records)")
    s.set_defaults(func=cmd_report)
    return s


def cmd_report(args):
    """The ``mdh report RESULTS... --out FILE`` verb; returns the exit code 0."""
    from mdh_core.show.report import write_report

    res = write_report(args.results, args.out, case=args.case)
    what = "report" if res["kind"] == "run" else f"comparison of {len(res['runs'])} runs"
    print(f"wrote {res['out']} ({what}, {res['bytes'] / 1e6:.2f} MB) in {res['seconds']:.2f} s")
    return 0
