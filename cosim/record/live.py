"""The live view: the log's display stream served over the Foxglove WebSocket protocol while the run goes on.

`LiveServer` is a sink the `McapLog` tees into (`McapLog(..., live=server)`): the
display-rate channels the log registers (/cosim/status and the Foxglove view's topics
through `McapLog.add_topic`; not the per-instance channels, every step at 1 kHz, which
only the file gets) are advertised on the server under the same topic, schema name and
schema, and every message the log writes on them is published there with the same
bytes and the same log time. It uses the official
`foxglove-sdk` server (optional extra ``live``: ``pip install 'scara-cosim[live]'``),
with a context of its own, so nothing else in the process logs to it. The port is
checked when the server is made (a taken port fails before the run), the server
listens from the run's first message on, when every channel exists: a client
connecting earlier is refused and retries, as Foxglove and Lichtblick do.

The server also publishes the log time of the messages as its clock (the
protocol's Time capability, before a message at least `CLOCK_STEP_NS` later than
the last time sent), so a client's time is the simulated time: Foxglove and
Lichtblick otherwise take their wall clock as the current time, far from the
messages' times, and warn about it ("Message receiveTime very different from
player.currentTime"). They also stamp a live message with their current time
when it arrives, not with its log time, so the clock's step is the resolution
of their live plots' time axis: the display step, 20 ms, on which the display
topics come (a finer clock only fills the clients' control queue: a time message
is control-plane, and a client whose control queue fills is disconnected).

What makes a plot's time axis the run's: Lichtblick's live (foxglove-websocket)
player takes as its start time the first time message it gets after the server's
`serverInfo` (and lowers it to any earlier time it gets later); a plot's x is a
message's receive time minus that start, computed once, when the message arrives.
So a client that connected mid-run counted its axes from its connection, and one
that reconnected kept the points it had and drew the new ones from a new origin,
back in time (a live plot never drops its points, not even on a seek). The
protocol has no "start time" of its own (the SDK's `playback_time_range` goes
with playback control, which Lichtblick 1.28's live player ignores), and
foxglove-sdk 0.30 sends a time only to every client at once (`broadcast_time`).
So when a client the server has not seen subscribes (one that reconnects is a new
client), the next message is preceded by the run's start (the log time of its
first message) and then its own log time, sent on the run's thread, so that the
clock goes back only to the start: the client's first time is the run's start,
and its axes are simulated time from it. (The SDK can route a message or two to
a new subscription before it tells the listener; sent from the listener's own
thread, they could come out of order with the clock: a trace back by a step.)
A client already connected sees the time go back to the start and on again,
which the app takes for a seek: it drops the messages it had not yet handed to
its panels (at most a display step's worth) and keeps its plots and their axes.

Backlog: `BACKLOG` messages per client (the SDK's `message_backlog_size`, set here
on purpose), in each of the SDK's two queues: data (the messages) and control (the
clock). At real time a client gets about 160 data messages a second (/tf,
/cosim/estimates and /cosim/image_error at 50 Hz, the image and its marks at 5,
the calibration and the scene at 1) and 50 clock messages. A client that stops
reading, measured on 127.0.0.1 with one that paused for a time in a paced run:
first the sockets' buffers fill (several MB; a 38 s pause lost nothing, far less
over a network), then, by the SDK's rule, the server drops the oldest data
messages and keeps the latest 1024 (about 6 s of the stream), and when the
control queue is full too (1024 clock messages, 20 s at real time) it disconnects
the client ("Disconnected because the message backlog on the server is full": a
60 s pause got that). Lichtblick then reconnects within 3 s, with the axes as
above. The run never waits for a client.

The camera image is the exception to "every message": when it was raw pixels (1.2 MB of
JSON a frame), 50 frames a second at real time were more than a browser decodes and draws,
and Lichtblick stopped painting under it; the PNG frames are 12 kB of JSON, but 50 of them
a second are still 50 image decodes, and on this project's 2-core machine the live layout
does not keep up at real time even without the image (docs/foxglove.md), so the thinning
stays. A channel added as `thinned` (the image and its annotations) is served at most
every `image_step_ns` of log time (`--live-image-step`, default 0.2 s), on the same times
for both, whether or not anyone listens; the file keeps every frame.

No client, no cost beyond one check per message: a channel nobody subscribed to has
no sink, and the message is not handed to the SDK at all. A slow client does not
slow the run either: the SDK keeps a bounded backlog per client and drops the oldest
messages.
"""

from __future__ import annotations

import socket

from ..errors import LiveError

__all__ = ["LiveServer", "LiveError", "DEFAULT_PORT", "DEFAULT_HOST", "DEFAULT_IMAGE_STEP_NS"]

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
CLOCK_STEP_NS = 20_000_000           # the display step (`system.scenario.DEFAULT_DISPLAY_STEP_NS`)
BACKLOG = 1024                       # messages buffered per client (data and control planes each)
DEFAULT_IMAGE_STEP_NS = 200_000_000   # the live image: 5 frames a second of log time


class LiveServer:
    """A Foxglove WebSocket server on `host`:`port` (0: any free port; see `port`); its thinned channels
    at most every `image_step_ns` (0: every message)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, name: str = "scara-cosim",
                 image_step_ns: int = DEFAULT_IMAGE_STEP_NS):
        try:
            import foxglove
        except ImportError as exc:
            raise LiveError("--live needs the foxglove-sdk package: pip install 'scara-cosim[live]'") from exc
        self._foxglove = foxglove
        self._context = foxglove.Context()
        self.host, self.name = host, name
        self.port = _free_port(host, port)
        self._server = None      # started at the first message: see `publish`
        self._channels: list = []
        self._steps: list[int] = []          # per channel: its least log time between two messages served
        self._next_ns: list[int] = []        # per channel: the log time its next message must reach
        self.image_step_ns = image_step_ns
        self._clock_ns = -CLOCK_STEP_NS      # the last time sent as the server's clock
        self._start_ns = 0                   # the run's start: the log time of its first message
        self._joined = False                 # a client subscribed that has not had the start yet
        self._listener = _Joins(self._welcome)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def add_channel(self, topic: str, schema_name: str, schema: bytes, thinned: bool = False,
                    encoding: str = "json") -> int:
        """Advertise a channel: `encoding` "json" with a jsonschema, or "protobuf" with a
        FileDescriptorSet; returns the handle for `publish`. A `thinned` channel is served at most
        every `image_step_ns` of log time."""
        fx = self._foxglove
        schema_encoding = "jsonschema" if encoding == "json" else "protobuf"
        self._channels.append(fx.Channel(topic, message_encoding=encoding,
                                         schema=fx.Schema(name=schema_name, encoding=schema_encoding, data=schema),
                                         context=self._context))
        self._steps.append(self.image_step_ns if thinned else 0)
        self._next_ns.append(-(1 << 62))
        return len(self._channels) - 1

    def publish(self, handle: int, log_time_ns: int, payload: bytes) -> None:
        """One message, already encoded, if anyone listens on its channel."""
        if self._server is None:
            self._start_ns = log_time_ns
            self._start()
        step = self._steps[handle]
        if step:   # thinned on log time alone, so every client and the file's reader can tell which
            if log_time_ns < self._next_ns[handle]:
                return
            self._next_ns[handle] = log_time_ns + step
        channel = self._channels[handle]
        if channel.has_sinks():
            if self._joined:    # a new client: the run's start first, then the time (see the module's doc)
                self._joined = False
                self._server.broadcast_time(self._start_ns)
                self._clock_ns = log_time_ns - CLOCK_STEP_NS
            if log_time_ns >= self._clock_ns + CLOCK_STEP_NS:
                self._server.broadcast_time(log_time_ns)
                self._clock_ns = log_time_ns
            channel.log(payload, log_time=log_time_ns)

    def _start(self) -> None:
        """Serve, once every channel exists: a client then gets them all in its first advertisement.
        (A channel added while a client connects can be advertised to it before the server knows it,
        and the client's subscription is refused: "Unknown channel ID", seen with foxglove-sdk 0.30.)"""
        fx = self._foxglove
        try:
            self._server = fx.start_server(name=self.name, host=self.host, port=self.port, context=self._context,
                                           message_backlog_size=BACKLOG, server_listener=self._listener,
                                           capabilities=[fx.websocket.Capability.Time])
        except RuntimeError as exc:   # FoxgloveError: Failed to bind port: Address already in use
            raise LiveError(f"cannot serve on {self.host}:{self.port}: "
                            f"{str(exc).removeprefix('FoxgloveError: ')}") from exc

    def _welcome(self) -> None:
        """A client the server has not seen subscribes (called on the SDK's thread): the next message sends
        the run's start and then its own time first, on the run's thread, in order with the clock."""
        self._joined = True

    def close(self) -> None:
        """Stop serving (the clients are disconnected); called once, whatever happened."""
        for channel in self._channels:
            channel.close()
        if self._server is not None:
            self._server.stop()


class _Joins:
    """The server's listener: calls `welcome` at the first subscription of each client (a client that comes
    back is a new client to the server, with a new id). The SDK calls it on a thread of its own."""

    def __init__(self, welcome):
        self._welcome = welcome
        self._seen: set[int] = set()

    def on_subscribe(self, client, channel) -> None:
        if client.id not in self._seen:
            self._seen.add(client.id)
            self._welcome()

    def on_unsubscribe(self, client, channel) -> None:
        pass


def _free_port(host: str, port: int) -> int:
    """`port` (0: one the system picks) if it can be bound on `host` now, checked before the run so that a
    taken port is an error before anything runs; the server binds it at the run's first message."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # as the server binds: TIME_WAIT is no obstacle
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise LiveError(f"cannot serve on {host}:{port}: {exc.strerror}") from exc
        return probe.getsockname()[1]
