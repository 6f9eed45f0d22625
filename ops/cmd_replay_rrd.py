"""``imrisk replay``: a stored mission as a rerun recording.

    imrisk replay --store DIR --mission ID --rrd FILE [--interaction I] [--spawn] [--no-robot]
                  [--screenshots DIR]

Writes FILE (.rrd, readable by any rerun 0.41 viewer or `rerun rrd verify`) with its
blueprint (the layout it opens with); see `imrisk.consumers.analysis.rerun_log` for the entities,
frames and timelines and `imrisk.consumers.analysis.rerun_blueprint` for the layout. ``--spawn``
also opens a viewer where a display exists; headless it says so on stderr and only writes
FILE. ``--screenshots DIR`` opens FILE in rerun's own viewer, headless (a Vulkan device is
needed; Debian's mesa-vulkan-drivers gives a software one), saves ``approach.png``,
``place.png`` and ``missed_grasp.png`` (see `rerun_viewer.mission_moments`) into DIR, prints
every error a view reports and exits 1 if there is any.
"""

from __future__ import annotations

import argparse

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", required=True, metavar="DIR", help="the store directory")
    parser.add_argument("--mission", required=True, metavar="ID", help="the mission to replay")
    parser.add_argument("--rrd", required=True, metavar="FILE", help="the .rrd file to write")
    parser.add_argument("--interaction", type=int, default=None, metavar="I", help="record only this interaction")
    parser.add_argument("--spawn", action="store_true", help="also stream to a rerun viewer (needs a display)")
    parser.add_argument("--no-robot", action="store_true", help="leave the Panda model out (smaller file)")
    parser.add_argument("--screenshots", metavar="DIR", default=None,
                        help="also save approach/place/missed-grasp PNGs from rerun's headless viewer into DIR")


def run(args: argparse.Namespace) -> int:
    import sys

    from imrisk.consumers.analysis.rerun_log import has_display, record_mission
    from imrisk.schemas.errors import ConfigError

    if args.interaction is not None and args.interaction < 0:
        raise ConfigError("must be >= 0", reason="bad_argument", field="interaction", value=args.interaction)
    spawn = args.spawn
    if spawn and not has_display():
        print("imrisk replay: no display here (headless: DISPLAY/WAYLAND_DISPLAY unset), not opening a viewer; "
              f"writing {args.rrd} only — open it with `rerun {args.rrd}` where a display exists", file=sys.stderr)
        spawn = False
    st = record_mission(args.store, args.mission, args.rrd, interaction=args.interaction,
                        robot=not args.no_robot, spawn=spawn)
    print(f"wrote {st.path}: {st.interactions} interaction(s), {st.samples} trajectory samples, "
          f"{st.bytes / 1e6:.2f} MB in {st.seconds:.2f} s")
    if getattr(args, "screenshots", None):
        from imrisk.consumers.analysis.rerun_viewer import mission_moments, save_screenshots

        moments = mission_moments(st)
        paths, errors = save_screenshots(st.path, args.screenshots, moments, settle_s=6.0)
        for m, path in zip(moments, paths):
            print(f"screenshot {path}: {m.caption}")
        for moment, view, summary in errors:
            print(f"imrisk replay: at {moment}, view {view!r} reports: {summary}", file=sys.stderr)
        if errors:
            return 1
    return 0
