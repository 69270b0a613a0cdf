"""``mdh info`` and ``mdh frames``: a video's header, and its frames as PNG for a person.

The work is :func:`mdh_core.io.video_info.read_video_header` and
:func:`mdh_core.show.frames.write_frames`; this module parses arguments and prints.
"""

import json


def add_video_parsers(subparsers):
    """Add ``mdh info`` and ``mdh frames`` to the CLI's subparsers."""
    s = subparsers.add_parser("info", help="a video's header: size, bit depth, fps, frames, trigger, exposure, camera")
    s.add_argument("video", help="a .cine, .mraw (.cih/.cihx beside it), .avi/.mp4/.mov/.mkv or a folder of images")
    s.add_argument("--json", action="store_true", help="print one JSON object (units in the key names, null if unknown)")
    s.set_defaults(func=cmd_info)

    s = subparsers.add_parser("frames", help="frames of a video as 8-bit PNG for a person -> <stem>_<frame>.png")
    s.add_argument("video", help="a .cine, .mraw, .avi/.mp4/.mov/.mkv or a folder of images")
    s.add_argument("--frames", required=True, metavar="LIST",
                   help="frame numbers from 0: 0,100,200 and ranges FIRST-LAST[:STEP] such as 0-100:10")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--contact-sheet", action="store_true",
                   help="also write contact.png: all frames as tiles with their frame numbers")
    s.set_defaults(func=cmd_frames)


def cmd_info(args):
    """The ``mdh info VIDEO [--json]`` verb; returns the exit code 0."""
    from mdh_core.io.video_info import format_header, read_video_header

    header = read_video_header(args.video)
    print(json.dumps(header.to_dict(), indent=2) if args.json else format_header(header))
    return 0


def cmd_frames(args):
    """The ``mdh frames VIDEO --frames LIST --out DIR [--contact-sheet]`` verb; returns 0."""
    from mdh_core.cli.progress import frame_progress
    from mdh_core.show.frames import write_frames

    res = write_frames(args.video, args.frames, args.out, contact=args.contact_sheet, progress=frame_progress())
    names = [p.name for p in res.paths]
    shown = ", ".join(names if len(names) <= 4 else names[:2] + ["..."] + names[-1:])
    print(f"wrote {len(names)} PNG frame(s) to {args.out}: {shown}")
    if res.contact_sheet is not None:
        print(f"wrote {res.contact_sheet} ({len(names)} tiles)")
    return 0
