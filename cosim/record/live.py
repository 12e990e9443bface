"""The live view: the log's topics served over the Foxglove WebSocket protocol while the run goes on.

`LiveServer` is a sink the `McapLog` tees into (`McapLog(..., live=server)`): every
channel the log registers (the per-instance channels, /cosim/status, the Foxglove
view's topics through `McapLog.add_topic`) is advertised on the server under the same
topic, schema name and JSON schema, and every message the log writes is published
there with the same bytes and the same log time. It uses the official
`foxglove-sdk` server (optional extra ``live``: ``pip install 'scara-cosim[live]'``),
with a context of its own, so nothing else in the process logs to it.

No client, no cost beyond one check per message: a channel nobody subscribed to has
no sink, and the message is not handed to the SDK at all. A slow client does not
slow the run either: the SDK keeps a bounded backlog per client and drops the oldest
messages.
"""

from __future__ import annotations

__all__ = ["LiveServer", "LiveError", "DEFAULT_PORT", "DEFAULT_HOST"]

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"


class LiveError(Exception):
    """The live server could not start (the SDK is missing, the port is taken)."""


class LiveServer:
    """A Foxglove WebSocket server on `host`:`port` (0: any free port; see `port`)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, name: str = "scara-cosim"):
        try:
            import foxglove
        except ImportError as exc:
            raise LiveError("--live needs the foxglove-sdk package: pip install 'scara-cosim[live]'") from exc
        self._foxglove = foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        except RuntimeError as exc:   # FoxgloveError: Failed to bind port: Address already in use
            raise LiveError(f"cannot serve on {host}:{port}: {str(exc).removeprefix('FoxgloveError: ')}") from exc
        self.host = host
        self.port = self._server.port
        self._channels: list = []

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def add_channel(self, topic: str, schema_name: str, schema: bytes) -> int:
        """Advertise a JSON channel with its jsonschema; returns the handle for `publish`."""
        fx = self._foxglove
        self._channels.append(fx.Channel(topic, message_encoding="json",
                                         schema=fx.Schema(name=schema_name, encoding="jsonschema", data=schema),
                                         context=self._context))
        return len(self._channels) - 1

    def publish(self, handle: int, log_time_ns: int, payload: bytes) -> None:
        """One message, already JSON-encoded, if anyone listens on its channel."""
        channel = self._channels[handle]
        if channel.has_sinks():
            channel.log(payload, log_time=log_time_ns)

    def close(self) -> None:
        """Stop serving (the clients are disconnected); called once, whatever happened."""
        for channel in self._channels:
            channel.close()
        self._server.stop()
