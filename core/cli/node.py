"""``primas node --source SRC --camera INDEX --to HOST:PORT [--fps F]``: one camera node.

Reads frames from SRC (a device index, a video file, a folder of images, an rtsp:// or
http:// URL, or ``replay:FILE.csv``), reduces each to marker centres and sends one packet
per frame to the host (:func:`core.session.live.stream_camera`, see :mod:`core.live.node`).
SIGINT/SIGTERM stop it cleanly; the last line is
``sent=N skipped=N dropped=N errors=N markers=N synced=0|1 seconds=S cpu=S``.
"""

from __future__ import annotations

import signal
import sys
import threading

NAME = "node"
HELP = "stream one camera's marker centres to a live host"


def add_arguments(parser) -> None:
    parser.add_argument("--source", required=True, metavar="SRC",
                        help="device index, video file, image folder, rtsp:// or http:// URL, "
                             "or replay:FILE.csv (frame,x,y)")
    parser.add_argument("--camera", required=True, type=int, metavar="INDEX",
                        help="this camera's index in the host's calibration")
    parser.add_argument("--to", required=True, metavar="HOST:PORT", help="the host's address")
    parser.add_argument("--fps", type=float, default=None, metavar="F",
                        help="rate of files and replays (default: the host's rate)")
    parser.add_argument("--frames", type=int, default=None, help="stop after N frames")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds")
    parser.add_argument("--threshold", type=float, default=None, metavar="T",
                        help="comparator level in raw counts (default: half the image maximum)")
    parser.add_argument("--method", default="interpolated", help="centre estimator")
    parser.add_argument("--min-area", type=int, default=1, metavar="A")
    parser.add_argument("--simulate-loss", type=float, default=0.0, metavar="P",
                        help="drop this fraction of packets on purpose (testing)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the simulated loss")
    parser.add_argument("--join-timeout", type=float, default=10.0, metavar="S",
                        help="wait up to S seconds for the host's answer, then run on the "
                             "node's own clock")
    parser.add_argument("--no-skip", action="store_true",
                        help="send every frame of a file even when behind schedule")
    parser.add_argument("--quiet", action="store_true", help="no status line every second")


def run(args) -> int:
    from ..errors import InputError
    from ..session.live import stream_camera

    if args.camera < 0 or args.camera > 65535:
        raise InputError(f"--camera must be between 0 and 65535; got {args.camera}")
    if args.fps is not None and not 0 < args.fps <= 10_000:
        raise InputError(f"--fps must be a positive rate up to 10000 Hz; got {args.fps}")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    log = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    stats = stream_camera(args.source, args.camera, args.to, threshold=args.threshold,
                          method=args.method, min_area=args.min_area,
                          join_timeout=args.join_timeout, fps=args.fps, frames=args.frames,
                          duration=args.duration, loss=args.simulate_loss, seed=args.seed,
                          stop=stop, log=log, skip_late=not args.no_skip)
    print(stats.line(), flush=True)
    return 0
