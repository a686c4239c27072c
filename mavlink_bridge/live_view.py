"""The `--live` port: the foxglove-sdk WebSocket server, reachable with either subprotocol name.

foxglove-sdk 0.30.3's server accepts only the `foxglove.sdk.v1` subprotocol (and answers HTTP 400
to a client that offers none of its names), while Lichtblick (up to at least v1.28.1, the shared
build) and older Foxglove Studio releases offer only `foxglove.websocket.v1`, the protocol's
original name. The messages on the wire are the same protocol: sdk.v1 is the new name of
websocket.v1 for the subset those viewers use (serverInfo, advertise, subscribe, message data,
time), and the viewers ignore capabilities they do not know.

`SubprotocolBridge` listens on the public port and forwards each TCP connection to the SDK server
on a private port of 127.0.0.1. In the HTTP upgrade request only the `Sec-WebSocket-Protocol`
header is touched: a client that offers `foxglove.websocket.v1` but not `foxglove.sdk.v1` gets
`foxglove.sdk.v1` offered in its place, and the server's answer names `foxglove.websocket.v1`
back, so the client sees the name it asked for. Every other byte, the handshake key and accept
included (they do not cover the subprotocol), passes unchanged in both directions.
"""

from __future__ import annotations

import re
import socket
import threading

SDK_PROTOCOL = "foxglove.sdk.v1"
LEGACY_PROTOCOL = "foxglove.websocket.v1"
_PROTOCOL_HEADER = re.compile(rb"^sec-websocket-protocol:[ \t]*([^\r\n]*?)[ \t]*(?=\r?$)", re.IGNORECASE | re.MULTILINE)
_MAX_HEAD = 64 * 1024


def _read_head(sock: socket.socket) -> tuple[bytes, bytes]:
    """An HTTP head (up to and with the blank line) and whatever came after it."""
    buf = b""
    while b"\r\n\r\n" not in buf:
        chunk = sock.recv(4096)
        if not chunk or len(buf) > _MAX_HEAD:
            raise ConnectionError("closed or oversized before the end of the HTTP head")
        buf += chunk
    head, _, rest = buf.partition(b"\r\n\r\n")
    return head + b"\r\n\r\n", rest


def rewrite_request(head: bytes) -> tuple[bytes, bool]:
    """The upgrade request as forwarded, and whether the client asked for the legacy name only."""
    m = _PROTOCOL_HEADER.search(head)
    if m is None:
        return head, False
    offered = [p.strip() for p in m.group(1).decode("latin-1").split(",")]
    if SDK_PROTOCOL in offered or LEGACY_PROTOCOL not in offered:
        return head, False
    return head[: m.start()] + f"Sec-WebSocket-Protocol: {SDK_PROTOCOL}".encode() + head[m.end() :], True


def rewrite_response(head: bytes) -> bytes:
    """The server's answer with the legacy name in place of `foxglove.sdk.v1`."""
    m = _PROTOCOL_HEADER.search(head)
    if m is None or m.group(1).decode("latin-1") != SDK_PROTOCOL:
        return head
    return head[: m.start()] + f"sec-websocket-protocol: {LEGACY_PROTOCOL}".encode() + head[m.end() :]


def _pipe(src: socket.socket, dst: socket.socket) -> None:
    try:
        while chunk := src.recv(65536):
            dst.sendall(chunk)
    except OSError:
        pass
    finally:
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


class SubprotocolBridge:
    """Listens on host:port (0 picks a free one, see `port`) and forwards to 127.0.0.1:upstream."""

    def __init__(self, host: str, port: int, upstream: int):
        self.upstream = upstream
        self._sock = socket.create_server((host, port))
        self.port = self._sock.getsockname()[1]
        self._closed = threading.Event()
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._accept, name="live-view-bridge", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._sock.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(client,), daemon=True).start()

    def _serve(self, client: socket.socket) -> None:
        try:
            server = socket.create_connection(("127.0.0.1", self.upstream), timeout=10)
        except OSError:
            client.close()
            return
        with self._lock:
            self._conns |= {client, server}
        try:
            head, rest = _read_head(client)
            head, legacy = rewrite_request(head)
            server.sendall(head + rest)
            answer, rest = _read_head(server)
            client.sendall((rewrite_response(answer) if legacy else answer) + rest)
            server.settimeout(None)
            up = threading.Thread(target=_pipe, args=(client, server), daemon=True)
            up.start()
            _pipe(server, client)
            up.join()
        except (OSError, ConnectionError):
            pass
        finally:
            with self._lock:
                self._conns -= {client, server}
            client.close()
            server.close()

    def close(self) -> None:
        """Stop listening and cut every forwarded connection."""
        self._closed.set()
        try:
            self._sock.shutdown(socket.SHUT_RDWR)  # wakes the blocked accept() on Linux
        except OSError:
            pass
        self._sock.close()
        with self._lock:
            conns = list(self._conns)
        for s in conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._thread.join(5)
