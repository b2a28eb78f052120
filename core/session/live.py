"""Live capture of a session from its files and options: the host and the camera nodes.

* :class:`LiveCapture` — the live host (:class:`core.live.host.Host`) built from the
  session's calibration, marker set and figure files, with its UDP socket, an optional OSC
  publisher (:class:`core.live.osc.OscPublisher`) and a recording
  (:class:`core.live.recorder.Recorder`). ``primas host`` serves it on the main thread,
  the Blender add-on's Capture panel on a worker thread.
* :func:`stream_camera` — one camera node (:func:`core.live.node.run_node`) with the
  centre detector and join timeout of ``primas node``'s options.
"""

from __future__ import annotations

import functools
import socket

from ..errors import InputError
from ..formats.calibration_toml import load_calibration
from ..live.host import Host, bind_udp, parse_address
from ..live.osc import OscPublisher
from ..live.recorder import Recorder
from ..rig.figure import load_figure
from ..rig.markerset import load_markerset

#: Seconds :func:`core.live.node.join` waits for the host's answer to each HELLO.
_HELLO_WAIT = 0.2


class LiveCapture:
    """A live host built from files, bound to its socket, publishing and recording.

    Parameters
    ----------
    calibration : path
        Camera calibration TOML; nodes name cameras by their index in it.
    listen : str
        ``HOST:PORT`` (a bare ``PORT`` binds 127.0.0.1; port 0: any free one) to receive
        the nodes' packets on.
    markerset : path, optional
        Marker set TOML: label the markers.
    figure : path or "builtin", optional
        The figure the marker set is on (labels the markers of hinge segments);
        ``"builtin"``: the built-in figure.
    osc : str, optional
        ``HOST:PORT``: send one OSC bundle per published frame there.
    **options
        Of :class:`core.live.host.Host`: ``rate`` (Hz), ``deadline`` (s), ``camera_timeout``
        (s), ``lead`` (s), ``matcher``, ``max_lag`` (s), ``guided``, ...

    Attributes
    ----------
    host : core.live.host.Host
    sock : socket.socket
        The bound UDP socket.
    listen : (str, int)
        The address asked for (``listen`` parsed).
    address : (str, int)
        The address bound (the port chosen when 0 was asked for).
    publisher : core.live.osc.OscPublisher or None
    recorder : core.live.recorder.Recorder or None
        The recording running (:meth:`start_recording`).

    Raises
    ------
    InputError
        A file cannot be read, an address is malformed or the port is taken (nothing is
        left open then).
    """

    def __init__(self, calibration, *, listen: str = "127.0.0.1:9870", markerset=None,
                 figure=None, osc: str | None = None, **options):
        cameras = load_calibration(calibration)
        ms = load_markerset(markerset) if markerset else None
        fig = load_figure(None if figure == "builtin" else figure) if figure else None
        self.host = Host(cameras, markerset=ms, figure=fig, **options)
        self.listen = parse_address(listen)
        self.sock = bind_udp(*self.listen)
        self.address = self.sock.getsockname()
        self.publisher = self.recorder = None
        try:
            if osc:
                self.publisher = self.host.subscribe(OscPublisher(parse_address(osc)))
        except BaseException:
            self.sock.close()
            raise

    @property
    def receive_buffer(self) -> int:
        """The socket's receive buffer (bytes), as the kernel granted it."""
        return self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    def serve(self, **options) -> None:
        """Receive and publish until stopped (:meth:`core.live.host.Host.serve`'s
        ``stop``, ``duration``, ``report``, ``report_every``)."""
        self.host.serve(self.sock, **options)

    def start_recording(self, path, *, metadata=None):
        """Record every published frame to ``path`` (a crash-safe journal, the C3D written
        by :meth:`stop_recording`); returns the :class:`~core.live.recorder.Recorder`
        (``recovered`` names a crashed take's C3D recovered on the way).

        Raises
        ------
        InputError
            A recording is running already.
        """
        if self.recorder is not None:
            raise InputError(f"already recording to {self.recorder.path}; stop recording "
                             "first")
        self.recorder = Recorder(path, rate=self.host.rate, labels=self.host.names,
                                 cameras=list(self.host.cameras.names), metadata=metadata)
        self.host.subscribe(self.recorder)
        return self.recorder

    def stop_recording(self):
        """End the recording: the C3D written (None when no frame was recorded, or nothing
        was being recorded)."""
        recorder, self.recorder = self.recorder, None
        if recorder is None:
            return None
        self.host.unsubscribe(recorder)
        return recorder.close()

    def close(self):
        """Close the socket and the OSC publisher and end the recording; returns
        :meth:`stop_recording`'s C3D. Stop :meth:`serve` first."""
        self.sock.close()
        if self.publisher is not None:
            self.publisher.close()
        return self.stop_recording()


def stream_camera(source, camera: int, to: str, *, threshold: float | None = None,
                  method: str = "interpolated", min_area: int = 1,
                  join_timeout: float = 10.0, **options):
    """Stream one camera's marker centres to the host at ``to`` until the source ends or
    ``options["stop"]`` is set.

    Parameters
    ----------
    source : str
        See :func:`core.live.node.open_source`.
    camera : int
        This camera's index in the host's calibration.
    to : str
        The host's ``HOST:PORT``.
    threshold, method, min_area
        Of :func:`core.detect.detect_markers`, for image sources.
    join_timeout : float
        Seconds to wait for the host's answer before running on the node's own clock.
    **options
        Of :func:`core.live.node.run_node` (``fps``, ``frames``, ``duration``, ``loss``,
        ``seed``, ``stop``, ``log``, ``skip_late``, ...).

    Returns
    -------
    core.live.node.NodeStats
    """
    from ..detect.processor import detect_markers
    from ..live.node import run_node

    address = parse_address(to)
    detect = functools.partial(detect_markers, threshold=threshold, method=method,
                               min_area=min_area)
    return run_node(source, camera, address, detect=detect,
                    join_tries=max(1, int(round(join_timeout / _HELLO_WAIT))), **options)
