"""``python -m tracker_server.synthetic SCENARIO OUT.avi``: render a scenario to a video file."""

from __future__ import annotations

import argparse
import sys

from tracker_server.synthetic.performer import SCENARIOS, SyntheticPerformer, write_video


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m tracker_server.synthetic",
        description="Render a synthetic beaded-face video (lossless AVI).",
    )
    p.add_argument("scenario", help=f"one of {', '.join(SCENARIOS)}")
    p.add_argument("out", help="output .avi path")
    p.add_argument("--frames", type=int, default=None, help="frame count (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        perf = SyntheticPerformer(
            args.scenario,
            seed=args.seed,
            n_frames=args.frames
            if args.frames is not None
            else (SCENARIOS.get(args.scenario, SCENARIOS["calm"]).n_frames or 300),
        )
        out = write_video(perf, args.out)
    except (ValueError, OSError) as e:
        print(f"synthetic: error: {e}", file=sys.stderr)
        return 2
    print(
        f"wrote {perf.n_frames} frames of {perf.scenario!r} ({perf.size[0]}x{perf.size[1]}) to {out}; "
        f"bead HSV bounds {list(perf.hsv_low)}..{list(perf.hsv_high)}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
