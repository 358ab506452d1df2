"""Serve a run live to the Foxglove app over its WebSocket protocol (foxglove-sdk), the same topics as the file.

``FoxgloveLive(recorder.channel_specs(), port=8765)`` advertises one channel per recorded topic with the
file's schema; pass it as the recorder's ``mirror`` so every message written is also broadcast, with
log time = simulated time. Binds to loopback unless ``host`` says otherwise.
"""

from __future__ import annotations

from cosim.errors import CosimError


class FoxgloveLive:
    """A Foxglove WebSocket server mirroring the recorder's channels (call it with topic, log time, payload)."""

    def __init__(self, specs: dict[str, tuple[str, str, str, bytes]], *, host: str = "127.0.0.1", port: int = 8765,
                 name: str = "cosim"):
        try:
            import foxglove
        except ImportError:
            raise CosimError("the live Foxglove server needs the foxglove-sdk package", field="--foxglove") from None
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        except Exception as exc:  # foxglove raises its own error types (e.g. the port is taken)
            raise CosimError(f"cannot serve on {host}:{port}: {exc}", field="--foxglove") from None
        self.channels = {
            topic: foxglove.Channel(topic, message_encoding=enc,
                                    schema=foxglove.Schema(name=sname, encoding=senc, data=sdata),
                                    context=self.context)
            for topic, (enc, sname, senc, sdata) in specs.items()
        }

    @property
    def port(self) -> int:
        return int(self.server.port)

    def __call__(self, topic: str, log_time_ns: int, data: bytes) -> None:
        ch = self.channels.get(topic)
        if ch is not None:
            ch.log(data, log_time=log_time_ns)

    def close(self) -> None:
        self.server.stop()
