"""``mdh seed CASE.toml [--frame N] [--hints HINTS.csv]``: identify the targets of one frame and write
the seeds (argument parsing and printing; the work is :func:`mdh_core.track.seed_outputs.seed_command`)."""

from __future__ import annotations


def cmd_seed(args):
    from mdh_core.track.seed_outputs import seed_command

    run = seed_command(args.case, frame=args.frame, hints_path=args.hints,
                       corner_half_window_px=args.chessboard_window)
    print_seed_run(run)
    return 0


def print_seed_run(run):
    """Print what a :class:`mdh_core.track.seed_outputs.SeedRun` did (also used by ``mdh init``)."""
    for s in run.cameras:
        rms = ", ".join(f"{o} {r:.3f} px ({s.pose_source[o]})" for o, r in s.rms_px.items())
        line = f"{s.camera}: {len(s.identified)} targets identified, {len(s.not_found)} predicted but not found"
        print(f"{line}; pose RMS {rms}")
        for owner, why in s.not_identified.items():
            print(f"  {owner}: not identified ({why})")
        for owner, sym in getattr(s, "symmetry", {}).items():
            print(f"  {owner}: {sym['message']}")
        if s.not_found:
            print(f"  not found: {', '.join(sorted(s.not_found))}")
        if s.faces_away:
            print(f"  facing away from the camera (by the body's mesh): {', '.join(sorted(s.faces_away))}")
    n_keys = sum(len(k) for k in run.case_keys_added.values())
    added = " (added to [tracking])" if run.seeds_added_to_case else ""
    print(f"wrote {run.seeds_path}{added}, {run.report_path}, {', '.join(p.name for p in run.pictures)}; "
          f"{n_keys} per-target keys added to the case")


def add_seed_parser(sub):
    """Add the ``seed`` verb to the ``mdh`` sub-parsers."""
    s = sub.add_parser("seed", help="identify the targets of one frame from hints or calibrated orientations "
                                    "-> seeds file, seeds_<camera>.png, seed_report.json beside the case")
    s.add_argument("case", help="case TOML")
    s.add_argument("--frame", type=int, default=0, help="video frame number, the same in every camera whatever its time_offset_ms (default 0)")
    s.add_argument("--hints", default=None, help="clicks CSV camera,target,u,v (px); >= 4 per camera for the car "
                                                 "(unless its calibration has T_car_from_cam) and per body")
    s.add_argument("--chessboard-window", type=int, default=None, metavar="HALF_PX",
                   help="the targets are chessboard X-corners: measure them with OpenCV cornerSubPix, "
                        "this half window in px (5: 11x11)")
    s.set_defaults(func=cmd_seed)
