"""Live capture on loopback: real ``primas host`` and ``primas node`` processes over UDP.

Scenarios (the issue's 60 s runs scaled to ``seconds``, default 6 s, so the whole module
stays under ~90 s on the shared 2-core machine):

1. **6 replay nodes at 100 Hz, 40 markers each** (the built-in walk, :func:`core.synth.live.
   live_scene`): frames lost at the host (goal 0) and the latency from a node's send (its
   host-clock stamp) to the 3-D frame being published, p50/p99, for complete frames
   (goal p99 < 5 ms), and that latency's parts: the nodes and network (earliest send to
   the frame's last packet in) and the host (last packet to published). Baseline: the
   host's work per frame in this process (below). The host runs with ``--figure builtin``
   (the scene's figure: the labeller's hinge markers). Frames the nodes skipped and
   datagrams the kernel dropped are counted apart from those the host lost.
2. **One node processing real 640 × 480 video at 100 Hz** (FFV1 file written with
   ``cv2.VideoWriter``, 30 markers, 300 frames): the rate it sustains and its CPU share
   (the node's process time over the wall time of its streaming loop); then unpaced (``--fps 10000 --no-skip``): the
   most it can do. Baseline: decoding the same file alone with ``cv2.VideoCapture``.
3. **Faults**: scenario 1 with 5 % of packets dropped by the nodes and camera 2 killed
   (SIGKILL) once a third of the frames are published, and restarted: the host keeps running, reconstructs from
   the remaining cameras, resumes the restarted one; incomplete frames are published at the
   deadline (10 ms) and their latency is reported apart.
4. **100 000 malformed packets** (random bytes, truncated, wrong version, huge counts, bad
   CRC, NaN rate in a control message, camera out of range, centres outside the image)
   sent at the host: it must not crash and must count every one.

The processing baseline is the host's own work per frame in this process, without the
network (:meth:`core.live.host.Host.handle` of the six packets until the frame is
published), with the tracker-guided reconstruction and, as its baseline, without
(:func:`core.reconstruct_frame` on every frame); thread CPU time.

Run: ``.venv/bin/python benchmarks/bench_live.py [--seconds S] [--only six,video,faults,
malformed]``.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.formats.calibration_toml import load_calibration  # noqa: E402
from core.live.host import Host  # noqa: E402
from core.live.node import read_replay  # noqa: E402
from core.live.packing import FRAME_HOST_CLOCK, pack_frame  # noqa: E402
from core.live.protocol import WELCOME, Control, pack_control  # noqa: E402
from core.rig.figure import load_figure  # noqa: E402
from core.rig.markerset import load_markerset  # noqa: E402
from core.synth.live import live_scene, write_marker_video  # noqa: E402

PRIMAS = [sys.executable, "-m", "core.cli"]
STAGE = "live"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spawn(args, **kw):
    return subprocess.Popen(PRIMAS + list(args), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


class _Host:
    """A ``primas host`` process whose output is read on threads (its per-second lines
    give the bench the host's running counts)."""

    def __init__(self, args):
        self.started = time.monotonic()
        self.proc = _spawn(["host", *args])
        self.lines, self.errors = [], []
        self.received = self.frames = 0
        self._out = threading.Thread(target=self._read, args=(self.proc.stdout, self.lines),
                                     daemon=True)
        self._err = threading.Thread(target=self._read, args=(self.proc.stderr, self.errors),
                                     daemon=True)
        self._out.start()
        self._err.start()
        end = time.monotonic() + 60
        while not any("listening" in e for e in self.errors) and time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"primas host failed: {''.join(self.errors)[-2000:]}")
            time.sleep(0.02)

    def _read(self, stream, sink):
        for line in stream:
            sink.append(line)
            if line.startswith("received="):
                fields = dict(kv.split("=", 1) for kv in line.split()[:5])
                self.received, self.frames = int(fields["received"]), int(fields["frames"])

    def finish(self, timeout):
        self.proc.send_signal(signal.SIGTERM)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            pid, status, usage = os.wait4(self.proc.pid, os.WNOHANG)
            if pid:
                break
            time.sleep(0.05)
        else:
            self.proc.kill()
            raise RuntimeError(f"primas host did not stop within {timeout} s of SIGTERM")
        self.proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.monotonic() - self.started
        self._out.join(10)
        self._err.join(10)
        if self.proc.returncode != 0:
            raise RuntimeError(f"primas host exited {self.proc.returncode}: "
                               f"{''.join(self.errors)[-2000:]}")
        res = _parse_host("".join(self.lines))
        res["host_cpu_share"] = (usage.ru_utime + usage.ru_stime) / wall
        return res


def _parse_host(out: str) -> dict:
    """Figures of ``primas host``'s final lines."""
    lines = out.strip().splitlines()
    last = dict(kv.split("=") for kv in lines[-1].split())
    res = {k: int(v) for k, v in last.items()}
    lat = next(line for line in lines if line.startswith("latency_ms complete"))
    vals = [float(v) for v in re.findall(r"p(?:50|99)=([-\w.]+)", lat)]
    res.update(complete_p50=vals[0], complete_p99=vals[1], incomplete_p50=vals[2],
               incomplete_p99=vals[3])
    res.update({k: int(v) for k, v in re.findall(
        r" (late|duplicate|errors|shed|socket_drops)=(\d+)", lat)})
    parts = next(line for line in lines if line.startswith("latency_parts_ms"))
    vals = [float(v) for v in re.findall(r"p(?:50|99)=([-\w.]+)", parts)]
    res.update(gather_p50=vals[0], gather_p99=vals[1], process_p50=vals[2],
               process_p99=vals[3])
    tail = next(line for line in lines if line.startswith("latency_tail_ms"))
    res.update({f"complete_{k}": float(v) for k, v in
                re.findall(r"(p90|p95|p99\.9|max|under_5ms)=([-\w.]+)", tail)})
    pts = next(line for line in lines if line.startswith("points_per_frame"))
    res.update({f"points_{k}": float(v) for k, v in re.findall(r"(\w+)=([\d.]+)", pts)})
    res["cameras"] = [dict((k, int(v)) for k, v in re.findall(r"(\w+)=(\d+)", line))
                      for line in lines if line.startswith("camera ")]
    return res


def _host(scene, port, seconds, *extra, report=None):
    """A host; ``report``: seconds between its statistics lines (None: quiet)."""
    return _Host(["--calibration", str(scene.calibration), "--listen", f"127.0.0.1:{port}",
                  "--markerset", str(scene.markerset), "--figure", "builtin",
                  "--duration", str(seconds),
                  *(["--quiet"] if report is None else ["--report-every", str(report)]),
                  *extra])


def _node(scene, c, port, *extra):
    return _spawn(["node", "--source", f"replay:{scene.replays[c]}", "--camera", str(c),
                   "--to", f"127.0.0.1:{port}", "--quiet", *extra])


def _finish(host, nodes, timeout):
    """The host's figures, with ``node_skipped``: frames the nodes skipped (behind their
    schedule by more than they catch up; a killed node's are unknown)."""
    skipped = 0
    for n in nodes:
        out, _ = n.communicate(timeout=timeout)
        last = out.strip().splitlines()[-1:] if out else []
        if last and last[0].startswith("sent="):
            skipped += int(dict(kv.split("=") for kv in last[0].split())["skipped"])
    res = host.finish(timeout)
    res["node_skipped"] = skipped
    return res


def processing_baseline(scene, n_frames=None, *, guided=True, defer=True):
    """The host's work per frame in this process, without the network, in thread CPU time
    (the machine is shared: wall time would count the other processes' turns):
    :meth:`Host.handle` of the six cameras' packets (decoding, validation, grouping,
    reconstruction, tracking, labelling) up to the published frame, and up to the end of
    the frame's work (the labeller's deferred search). Returns ``(p50, p99)`` of both
    (ms)."""
    cams = load_calibration(scene.calibration)
    reps = [read_replay(p)[1] for p in scene.replays]
    n = len(reps[0]) if n_frames is None else min(n_frames, len(reps[0]))
    packets = [[pack_frame(r[f], camera=c, frame=f, timestamp_us=f * 10_000,
                           flags=FRAME_HOST_CLOCK) for c, r in enumerate(reps)]
               for f in range(n)]
    now = [0]
    host = Host(cams, markerset=load_markerset(scene.markerset), figure=load_figure(),
                rate=scene.rate, guided=guided, defer_search=defer, max_lag=0,
                clock=lambda: now[0])
    for cs in host.camera_stats:
        cs.last_us = 0  # all six cameras are live from the start
    published, total = [], []
    host.subscribe(lambda _: published.append(time.thread_time()))
    for f in range(n):
        now[0] = f * 10_000
        t0 = time.thread_time()
        for p in packets[f]:
            host.handle(p, now[0])
        total.append(time.thread_time() - t0)
        published[-1] -= t0
    if host.stats.frames != n or host.stats.incomplete:
        raise RuntimeError(f"in-process host published {host.stats.frames} of {n} frames")
    # frames 0 to 2: the first labels (every segment searched)
    return (np.percentile(np.array(published[3:]) * 1e3, [50, 99]),
            np.percentile(np.array(total[3:]) * 1e3, [50, 99]))


def run_six(scene, seconds, *, loss=0.0, kill=None):
    """Scenario 1 (and 3 with ``loss`` and ``kill`` = camera to kill and restart)."""
    port = _free_port()
    lead = 2.0  # all six nodes have joined before frame 0
    host = _host(scene, port, seconds + lead + 30, "--lead", str(lead), report=0.2)
    extra = ["--simulate-loss", str(loss), "--seed"] if loss else []
    # every node stops at the replay's last frame (a restarted one too: it resumes at the
    # current frame)
    nodes = [_node(scene, c, port, *(extra + [str(c)] if loss else [])) for c in range(6)]
    restart_at = None
    if kill is not None:
        end = time.monotonic() + 60  # a third of the frames published, then kill
        while host.frames < len(scene.truth) / 3 and time.monotonic() < end:
            time.sleep(0.05)
        nodes[kill].send_signal(signal.SIGKILL)
        nodes[kill].wait(10)
        time.sleep(1.0)  # the host notices the silence
        restart_at = time.monotonic()
        nodes[kill] = _node(scene, kill, port, *(extra + [str(kill + 10)] if loss else []))
    res = _finish(host, nodes, timeout=seconds + 60)
    res["restart_at"] = restart_at
    return res


def _malformed_packets(n, rng):
    good = pack_frame(np.array([[100.0, 200.0], [300.5, 400.25]]), camera=0, frame=5,
                      timestamp_us=1)
    nan_ctrl = bytearray(pack_control(Control(WELCOME, rate=1.0)))
    nan_ctrl[40:44] = np.float32(np.nan).tobytes()
    nan_ctrl[-4:] = b"\0\0\0\0"
    nan_ctrl[-4:] = zlib.crc32(bytes(nan_ctrl)).to_bytes(4, "little")
    kinds = []
    for i in range(n):
        k = i % 8
        if k == 0:
            p = rng.bytes(int(rng.integers(0, 1500)))
        elif k == 1:
            p = good[: int(rng.integers(0, len(good)))]
        elif k == 2:
            p = good[:2] + bytes([int(rng.integers(2, 256))]) + good[3:]
        elif k == 3:
            p = good[:6] + int(rng.integers(3, 65536)).to_bytes(2, "little") + good[8:]
        elif k == 4:
            j = int(rng.integers(0, len(good)))
            p = good[:j] + bytes([good[j] ^ (1 << int(rng.integers(0, 8)))]) + good[j + 1:]
        elif k == 5:
            p = bytes(nan_ctrl)
        elif k == 6:
            p = pack_frame([[1.0, 1.0]], camera=int(rng.integers(6, 65536)), frame=5,
                           timestamp_us=1)
        else:
            p = pack_frame([[5000.0 + rng.random(), 10.0]], camera=0, frame=5, timestamp_us=1)
        kinds.append(p)
    return kinds


def run_malformed(scene, n=100_000, *, in_flight=2000, limit_s=60.0):
    """Send ``n`` malformed packets, keeping at most ``in_flight`` beyond what the host has
    reported receiving (its statistics lines, every 20 ms here), so the kernel's socket buffer never drops
    any: every packet sent reaches the host's validation."""
    port = _free_port()
    host = _host(scene, port, 120, report=0.02)
    packets = _malformed_packets(n, np.random.default_rng(0))
    t0 = time.perf_counter()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i, p in enumerate(packets):
            while i - host.received > in_flight and time.perf_counter() - t0 < limit_s:
                time.sleep(0.01)
            s.sendto(p, ("127.0.0.1", port))
    send_s = time.perf_counter() - t0
    end = time.monotonic() + 10
    while host.received < n and time.monotonic() < end:
        time.sleep(0.05)
    alive = host.proc.poll() is None
    res = host.finish(60)
    res.update(alive=alive, send_s=send_s)
    return res


def run_video(tmp, n_frames):
    truth_rng = np.random.default_rng(1)
    base = truth_rng.uniform([20, 20], [620, 460], (30, 2))
    frames = [base + 3 * np.sin(0.1 * f + np.arange(30))[:, None] for f in range(20)]
    cycle = [frames[f % 20] for f in range(n_frames)]
    video = write_marker_video(Path(tmp) / "cam.avi", cycle, fps=100.0, noise=0.01)
    import cv2

    cap = cv2.VideoCapture(str(video))
    t0 = time.perf_counter()
    while cap.read()[0]:
        pass
    decode_hz = n_frames / (time.perf_counter() - t0)
    cap.release()
    scene_cal = Path(tmp) / "scene" / "calibration.toml"
    out = {"decode_hz": decode_hz}
    for label, extra in (("paced", ["--fps", "100"]), ("unpaced", ["--fps", "10000",
                                                                     "--no-skip"])):
        port = _free_port()
        host = _Host(["--calibration", str(scene_cal), "--listen", f"127.0.0.1:{port}",
                      "--duration", "120", "--quiet", "--lead", "0.2"])
        node = _spawn(["node", "--source", str(video), "--camera", "0", "--to",
                       f"127.0.0.1:{port}", "--quiet", *extra])
        text, _ = node.communicate(timeout=120)
        stats = dict(kv.split("=") for kv in text.strip().splitlines()[-1].split())
        host.finish(30)
        out[label] = dict(sent=int(stats["sent"]), skipped=int(stats["skipped"]),
                          seconds=float(stats["seconds"]), cpu=float(stats["cpu"]))
    return out


def _six_rows(scene, seconds):
    n_frames = int(seconds * 100)
    (g50, g99), (w50, w99) = processing_baseline(scene)
    _, (u50, u99) = processing_baseline(scene, guided=False, defer=False)
    load0 = os.getloadavg()
    r = run_six(scene, seconds)
    load1 = os.getloadavg()
    expected = n_frames
    return [
        dict(stage=STAGE, figure="in-process host work per frame p50 (6 packets -> "
             "published)", value=g50, baseline=u50, ratio=g50 / u50,
             unit="ms CPU (baseline: all the work, unguided, search not deferred)"),
        dict(stage=STAGE, figure="in-process host work per frame p99 (-> published)",
             value=g99, baseline=u99, ratio=g99 / u99, unit="ms CPU (baseline: as above)"),
        dict(stage=STAGE, figure="in-process host work per frame p50 / p99 (all of it)",
             value=w99, baseline=u99, ratio=w99 / u99,
             unit=f"ms CPU p99, with the deferred search (p50 {w50:.3f}; baseline: "
                  f"unguided p99, p50 {u50:.3f})"),
        dict(stage=STAGE, figure=f"6 nodes x 40 markers @100 Hz, {seconds:g} s: frames "
             "published", value=r["frames"], baseline=expected,
             ratio=r["frames"] / expected, unit="frames (baseline: 100 Hz x duration)"),
        dict(stage=STAGE, figure="6 nodes: frames lost at the host", value=r["lost"],
             baseline=0, ratio=None,
             unit=f"frames (goal 0; of them shed by an overloaded host {r['shed']}; "
                  f"datagrams dropped by the kernel {r.get('socket_drops', 0)}; frames "
                  f"skipped by the nodes {r['node_skipped']})"),
        dict(stage=STAGE, figure="6 nodes: incomplete frames", value=r["incomplete"],
             baseline=0, ratio=None, unit=f"frames (late packets {r['late']})"),
        dict(stage=STAGE, figure="6 nodes: send->publish latency p50 (complete)",
             value=r["complete_p50"], baseline=g50, ratio=r["complete_p50"] / g50,
             unit="ms (baseline: in-process host work p50)"),
        dict(stage=STAGE, figure="6 nodes: send->publish latency p99 (complete)",
             value=r["complete_p99"], baseline=5.0, ratio=r["complete_p99"] / 5.0,
             unit=f"ms (baseline: 5 ms goal; in-process p99 {g99:.2f} ms)"),
        dict(stage=STAGE, figure="6 nodes: complete frames published within 5 ms of the send",
             value=r["complete_under_5ms"], baseline=1.0, ratio=r["complete_under_5ms"],
             unit=f"fraction (latency p90 {r['complete_p90']:.2f}, p95 {r['complete_p95']:.2f}"
                  f", p99.9 {r['complete_p99.9']:.1f}, max {r['complete_max']:.1f} ms)"),
        dict(stage=STAGE, figure="6 nodes: latency p99 parts: host (last packet -> "
             "published)", value=r["process_p99"], baseline=r["gather_p99"],
             ratio=r["process_p99"] / max(r["gather_p99"], 1e-9),
             unit=f"ms (baseline: nodes+network, earliest send -> last packet in; p50 "
                  f"{r['process_p50']:.2f} / {r['gather_p50']:.2f})"),
        dict(stage=STAGE, figure="6 nodes: host CPU share (whole process life)",
             value=r["host_cpu_share"], baseline=1.0, ratio=r["host_cpu_share"],
             unit="of one core (includes start-up and the lead)"),
        dict(stage=STAGE, figure="6 nodes: load average (1 min) before / after the run",
             value=load1[0], baseline=load0[0], ratio=load1[0] / max(load0[0], 1e-9),
             unit="(2 cores shared with other jobs)"),
    ]


def _video_rows(tmp):
    v = run_video(tmp, 300)
    rows = []
    for label in ("paced", "unpaced"):
        s = v[label]
        rate = s["sent"] / s["seconds"]
        base = 100.0 if label == "paced" else v["decode_hz"]
        rows.append(dict(stage=STAGE, figure=f"video node 640x480 30 markers, {label}: "
                         "sustained rate", value=rate, baseline=base, ratio=rate / base,
                         unit="frames/s sent (baseline: " + (
                             "100 Hz target" if label == "paced" else
                             "cv2 decode alone") + f"; skipped {s['skipped']})"))
        rows.append(dict(stage=STAGE, figure=f"video node, {label}: CPU share",
                         value=s["cpu"] / s["seconds"], baseline=1.0,
                         ratio=s["cpu"] / s["seconds"],
                         unit="of one core (process time / wall, streaming loop)"))
    return rows


def _fault_rows(scene, seconds):
    expected = int(seconds * 100)
    f = run_six(scene, seconds, loss=0.05, kill=2)
    cams = f["cameras"]
    others = np.mean([c["packets"] for i, c in enumerate(cams) if i != 2])
    return [
        dict(stage=STAGE, figure="faults (5 % loss, camera 2 killed+restarted): frames "
             "published", value=f["frames"], baseline=expected,
             ratio=f["frames"] / expected, unit="frames; host alive to the end"),
        dict(stage=STAGE, figure="faults: incomplete frames", value=f["incomplete"],
             baseline=f["frames"], ratio=f["incomplete"] / max(f["frames"], 1),
             unit="frames (baseline: all published)"),
        dict(stage=STAGE, figure="faults: frames lost at the host", value=f["lost"],
             baseline=0, ratio=None, unit=f"frames (shed {f['shed']})"),
        dict(stage=STAGE, figure="faults: points per incomplete frame",
             value=f["points_incomplete"], baseline=f["points_complete"],
             ratio=f["points_incomplete"] / max(f["points_complete"], 1e-9),
             unit="points (baseline: per complete frame)"),
        dict(stage=STAGE, figure="faults: camera 2 packets / others' mean",
             value=cams[2]["packets"], baseline=others, ratio=cams[2]["packets"] / others,
             unit=f"packets (restarts seen {cams[2]['restarts']}; resumed)"),
        dict(stage=STAGE, figure="faults: latency p50/p99 complete", value=f["complete_p99"],
             baseline=5.0, ratio=f["complete_p99"] / 5.0,
             unit=f"ms p99 (p50 {f['complete_p50']:.2f} ms; baseline 5 ms goal)"),
        dict(stage=STAGE, figure="faults: latency p50/p99 incomplete",
             value=f["incomplete_p99"], baseline=10.0, ratio=f["incomplete_p99"] / 10.0,
             unit=f"ms p99 (p50 {f['incomplete_p50']:.2f} ms; baseline: 10 ms deadline)"),
    ]


def _malformed_rows(scene):
    m = run_malformed(scene)
    return [
        dict(stage=STAGE, figure="100 000 malformed packets: counted malformed",
             value=m["malformed"], baseline=100_000, ratio=m["malformed"] / 100_000,
             unit=f"packets (received {m['received']}, frames {m['frames']}, host alive "
                  f"{m['alive']}, sent in {m['send_s']:.1f} s)"),
    ]


SCENARIOS = ("six", "video", "faults", "malformed")


def main(seconds: float = 6.0, only=SCENARIOS) -> list[dict]:
    """The rows of the scenarios named in ``only`` (default all, see :data:`SCENARIOS`)."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-live-") as tmp:
        n_frames = int(seconds * 100)
        scene = live_scene(Path(tmp) / "scene", n_frames, seed=3)
        if "six" in only:
            rows += _six_rows(scene, seconds)
        if "video" in only:
            rows += _video_rows(tmp)
        if "faults" in only:
            rows += _fault_rows(scene, seconds)
        if "malformed" in only:
            rows += _malformed_rows(scene)
        load = os.getloadavg()
        rows.append(dict(stage=STAGE, figure="load average at the end (1, 5 min)",
                         value=load[0], baseline=2.0, ratio=load[0] / 2.0,
                         unit=f"(2 cores; 5-min {load[1]:.2f})"))
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--only", default=",".join(SCENARIOS),
                        help=f"comma-separated scenarios of {', '.join(SCENARIOS)} "
                             "(default all)")
    args = parser.parse_args()
    only = tuple(x.strip() for x in args.only.split(",") if x.strip())
    unknown = set(only) - set(SCENARIOS)
    if unknown:
        parser.error(f"unknown scenarios {sorted(unknown)}; choose from {', '.join(SCENARIOS)}")
    from run_all import format_table

    t0 = time.time()
    table = main(args.seconds, only)
    print(format_table(table))
    print(f"total {time.time() - t0:.0f} s")
