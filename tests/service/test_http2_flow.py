"""gRPC at the HTTP/2 level, from a raw client (the h2 package): a stream whose client gives the
server no flow-control window, so that the first update of the session its first frame opened
can never be written, then lets the deadline pass or resets the stream. Nobody learnt that
session's id: it is released (it was left open, with its tracks, before)."""

from __future__ import annotations

import socket
import struct
import time

import h2.config
import h2.connection
import h2.events
import h2.settings
import pytest
from sattn_client.proto import predictor_pb2 as pb

PATH = "/sattn.v1.Predictor/StreamFrames"
FRAME = pb.Frame(t=1.0, detections=[pb.Detection(id="a", x=0.0, y=0.0),
                                    pb.Detection(id="b", x=1.0, y=0.0)]).SerializeToString()


class RawStream:
    """One HTTP/2 connection with one gRPC stream on it; window=1 gives the server one byte."""

    def __init__(self, port: int, window: int | None, timeout: str | None) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.conn = h2.connection.H2Connection(h2.config.H2Configuration(client_side=True))
        self.conn.initiate_connection()
        if window is not None:
            self.conn.update_settings({h2.settings.SettingCodes.INITIAL_WINDOW_SIZE: window})
        self.id = self.conn.get_next_available_stream_id()
        headers = [(":method", "POST"), (":scheme", "http"), (":path", PATH),
                   (":authority", f"127.0.0.1:{port}"), ("content-type", "application/grpc"),
                   ("te", "trailers")] + ([("grpc-timeout", timeout)] if timeout else [])
        self.conn.send_headers(self.id, headers)
        self.conn.send_data(self.id, struct.pack(">BI", 0, len(FRAME)) + FRAME)
        self.flush()
        self.data = b""

    def flush(self) -> None:
        if out := self.conn.data_to_send():
            self.sock.sendall(out)

    def read(self, seconds: float, acknowledge: bool) -> None:
        """What comes for a while; acknowledged (a window given back) only if asked."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                got = self.sock.recv(1 << 16)
            except TimeoutError:
                return
            if not got:
                return
            for ev in self.conn.receive_data(got):
                if isinstance(ev, h2.events.DataReceived):
                    self.data += ev.data
                    if acknowledge:
                        self.conn.acknowledge_received_data(ev.flow_controlled_length,
                                                            ev.stream_id)
            self.flush()

    def close(self) -> None:
        self.sock.close()


@pytest.mark.parametrize("end", ["deadline", "reset"])
def test_a_stream_that_never_lets_its_first_update_out_leaves_no_session(server, end):
    port = server.service.grpc_port
    sessions = server.metric("sattn_sessions_active")
    # control: the same stream with a window takes its frame, opens a session, answers
    ok = RawStream(port, None, None)
    ok.read(5, acknowledge=True)
    ok.close()
    assert len(ok.data) > 5 and server.metric("sattn_sessions_active") == sessions + 1
    frames = server.metric('sattn_frames_total{api="grpc"}')

    starved = RawStream(port, 1, "2S" if end == "deadline" else None)
    starved.read(2.5, acknowledge=False)  # the frame is taken; its update cannot go out
    if end == "reset":
        starved.conn.reset_stream(starved.id, 8)  # CANCEL
        starved.flush()
    assert server.metric('sattn_frames_total{api="grpc"}') == frames + 1  # (it was taken)
    deadline = time.monotonic() + 10
    while server.metric("sattn_sessions_active") != sessions + 1:
        assert time.monotonic() < deadline, "the session nobody knows of was not released"
        time.sleep(0.1)
    assert len(starved.data) <= 1  # (it got at most the one byte its window allowed)
    starved.close()
