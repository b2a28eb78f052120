"""``primas host --calibration CAL.toml --listen 127.0.0.1:PORT [--markerset MS.toml]
[--record TAKE] [--osc HOST:PORT] [--figure FIG.toml]``: the live reconstruction host.

Receives the camera nodes' packets, groups them by frame with a deadline, reconstructs,
tracks and labels each frame (:class:`core.live.host.Host`, built from the files by
:class:`core.session.live.LiveCapture`), sends it as an OSC bundle and records it. Prints
statistics every second and on exit (SIGINT/SIGTERM stop it cleanly); the last line is ``received=N malformed=N frames=N incomplete=N lost=N``.
"""

from __future__ import annotations

import signal
import sys
import threading

NAME = "host"
HELP = "receive camera nodes and reconstruct, track and label live"


def add_arguments(parser) -> None:
    parser.add_argument("--calibration", required=True, metavar="CAL.toml")
    parser.add_argument("--listen", default="127.0.0.1:9870", metavar="HOST:PORT",
                        help="address to receive on (default 127.0.0.1:9870; a bare PORT "
                             "binds 127.0.0.1)")
    parser.add_argument("--markerset", default=None, metavar="MS.toml",
                        help="label the markers with this marker set")
    parser.add_argument("--record", default=None, metavar="TAKE",
                        help="record to TAKE.c3d (journal flushed every second; a crashed "
                             "take's journal is recovered when run again)")
    parser.add_argument("--osc", default=None, metavar="HOST:PORT",
                        help="send one OSC bundle per frame to this address")
    parser.add_argument("--rate", type=float, default=100.0, help="capture rate, Hz")
    parser.add_argument("--deadline", type=float, default=None, metavar="MS",
                        help="publish a frame at most MS ms after its first packet "
                             "(default one frame period)")
    parser.add_argument("--camera-timeout", type=float, default=0.5, metavar="S",
                        help="stop waiting for a camera silent for S seconds")
    parser.add_argument("--lead", type=float, default=1.0, metavar="S",
                        help="frame 0 is S seconds after the first node joins")
    parser.add_argument("--figure", default=None, metavar="FIG.toml",
                        help="the figure the marker set is on (labels the markers of hinge "
                             "segments; 'builtin': the built-in figure)")
    parser.add_argument("--max-lag", type=float, default=2.0, metavar="S",
                        help="last resort when the host cannot keep up: drop frames more "
                             "than S seconds old (0: never; default 2); frames less late are "
                             "processed late, their latency says so")
    parser.add_argument("--unguided", action="store_true",
                        help="match every frame from scratch instead of starting from the "
                             "tracker's predictions")
    parser.add_argument("--matcher", default="plane", help="matcher of the reconstruction")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds")
    parser.add_argument("--report-every", type=float, default=1.0, metavar="S",
                        help="seconds between statistics lines (default 1)")
    parser.add_argument("--quiet", action="store_true", help="no line every second")


def run(args) -> int:
    from ..session.live import LiveCapture

    capture = LiveCapture(args.calibration, listen=args.listen, markerset=args.markerset,
                          figure=args.figure, osc=args.osc, rate=args.rate,
                          deadline=None if args.deadline is None else args.deadline / 1e3,
                          camera_timeout=args.camera_timeout, lead=args.lead,
                          matcher=args.matcher, max_lag=args.max_lag, guided=not args.unguided)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    recorder = None
    if args.record:
        recorder = capture.start_recording(args.record, metadata={
            "source": "primas host", "calibration": args.calibration})
        if recorder.recovered is not None:
            print(f"recovered the crashed take into {recorder.recovered}; recording to "
                  f"{recorder.path}", file=sys.stderr, flush=True)
    print(f"listening on {capture.listen[0]}:{capture.address[1]} for {capture.host.n_cameras} "
          f"cameras (receive buffer {capture.receive_buffer} bytes)", file=sys.stderr,
          flush=True)
    report = None if args.quiet else (lambda line: print(line, flush=True))
    try:
        capture.serve(stop=stop, duration=args.duration, report=report,
                      report_every=max(args.report_every, 0.01))
    finally:
        path = capture.close()
        if recorder is not None:
            print(f"recorded {recorder.frames} frames" + (f" to {path}" if path else
                  "; no C3D written"), file=sys.stderr, flush=True)
    _print_summary(capture.host)
    return 0


def _print_summary(host) -> None:
    """The host's statistics at the end, one line per kind (the last one
    ``received=N malformed=N frames=N incomplete=N lost=N``)."""
    s = host.summary()
    print(f"latency_ms complete p50={s['complete_p50_ms']:.3f} p99={s['complete_p99_ms']:.3f}"
          f" incomplete p50={s['incomplete_p50_ms']:.3f} p99={s['incomplete_p99_ms']:.3f} "
          f"late={s['late']} duplicate={s['duplicate']} errors={s['errors']} shed={s['shed']} "
          f"socket_drops={s['socket_drops']}",
          flush=True)
    print(f"latency_parts_ms complete gather p50={s['gather_p50_ms']:.3f} "
          f"p99={s['gather_p99_ms']:.3f} process p50={s['process_p50_ms']:.3f} "
          f"p99={s['process_p99_ms']:.3f}", flush=True)
    tail = " ".join(f"{k}={v:.3f}" for k, v in s["complete_tail_ms"].items())
    print(f"latency_tail_ms complete {tail} under_5ms={s['complete_under_5ms']:.4f}",
          flush=True)
    print(f"points_per_frame complete={s['points_complete']:.1f} "
          f"incomplete={s['points_incomplete']:.1f}", flush=True)
    for i, cam in enumerate(s["cameras"]):
        print(f"camera {i} {host.cameras.names[i]}: packets={cam['packets']} lost={cam['lost']} "
              f"late={cam['late']} restarts={cam['restarts']}", flush=True)
    if s["last_error"]:
        print(f"last error: {s['last_error']}", flush=True)
    if s["reasons"]:
        print("malformed: " + "; ".join(f"{k}: {v}" for k, v in s["reasons"].items()),
              flush=True)
    print(host.stats.line(), flush=True)
