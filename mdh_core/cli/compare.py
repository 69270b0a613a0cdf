"""``mdh compare``: film-derived against sensor head acceleration (argument parsing and printing).

The work is :func:`mdh_core.crashlab.isomme.compare_film_sensor`.
"""

from mdh_core.crashlab.isomme import DEFAULT_SENSOR_CODES, MAX_LAG_MS


def add_compare_parser(subparsers):
    """Add ``mdh compare`` to the CLI's subparsers (sets ``func=cmd_compare``)."""
    s = subparsers.add_parser(
        "compare", help="film-derived vs sensor head acceleration (ISO-MME) -> compare.png, compare.json")
    s.add_argument("kinematics", help="kinematics.csv written by mdh (head point, head frame components)")
    s.add_argument("--isomme", required=True, help="ISO-MME test folder or .mme file with the head accelerometers")
    s.add_argument("--codes", default=DEFAULT_SENSOR_CODES,
                   help="channel codes of the sensor's X,Y,Z head accelerations; ? matches any character "
                        "(default: the HEAD 0000 AC channels)")
    s.add_argument("--cfc", default="180", help="CFC class applied to the sensor channels before comparing "
                                               "(default 180, as for the film; 'none' to leave them)")
    s.add_argument("--max-lag-ms", type=float, default=MAX_LAG_MS, help="largest time offset searched (ms)")
    s.add_argument("--body", default="head", help="body of kinematics.csv to use (default head)")
    s.add_argument("--out", required=True, help="output folder")
    s.set_defaults(func=cmd_compare)
    return s


def cmd_compare(args):
    """The ``mdh compare KINEMATICS --isomme TEST --out DIR`` verb; returns the exit code 0."""
    from pathlib import Path

    from mdh_core.crashlab.isomme import compare_film_sensor

    report = compare_film_sensor(args.kinematics, args.isomme, args.out, codes=args.codes, cfc=args.cfc,
                                 max_lag_ms=args.max_lag_ms, body=args.body)
    out = Path(args.out)
    print(f"time offset {report['offset_ms']:+.3f} ms (sensor time = film time + offset), "
          f"correlation {report['correlation']:.4f}")
    print(f"peak resultant: film {report['peak_resultant_film_g']:.2f} g, sensor {report['peak_resultant_sensor_g']:.2f} g; "
          f"RMS difference of the resultant {report['rms_difference_resultant_g']:.2f} g")
    print(f"wrote {out / 'compare.png'} and {out / 'compare.json'}")
    return 0
