"""The room tests' NATS helpers: brokers (facecast_devtools.nats_server) and a tampering relay."""

from __future__ import annotations

import socket
import threading

from facecast_devtools.nats_server import NatsServer, server_binary, start_cluster, wait_routes

__all__ = ["NatsServer", "TamperingRelay", "server_binary", "start_cluster", "wait_routes"]


def _shut_both(*socks) -> None:
    """End both directions of a relayed connection (either side may be gone already)."""
    for s in socks:
        try:
            s.shutdown(2)
        except OSError:
            pass


class TamperingRelay:
    """A stand-in broker hop: a TCP relay between NATS clients and a server that flips one
    byte of the payload of every message whose subject contains ``marker``, as a
    compromised broker could. Everything else passes unchanged.

    Runs in its own thread; ``url`` is what clients connect to.
    """

    def __init__(self, upstream_port: int, marker: str = ".f.", offset: int = 12):

        self.upstream_port, self.marker, self.offset = upstream_port, marker.encode(), offset
        self.altered = 0
        self._listener = socket.socket()
        self._listener.bind(("127.0.0.1", 0))
        self._listener.listen(16)
        self.port = self._listener.getsockname()[1]
        self._stop = threading.Event()
        self._socks: list = []
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def url(self) -> str:
        return f"nats://127.0.0.1:{self.port}"

    def _accept(self) -> None:

        while not self._stop.is_set():
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            up = socket.create_connection(("127.0.0.1", self.upstream_port))
            self._socks += [client, up]
            threading.Thread(target=self._pipe, args=(client, up), daemon=True).start()
            threading.Thread(target=self._down, args=(up, client), daemon=True).start()

    def _pipe(self, src, dst) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        finally:
            _shut_both(src, dst)

    def _down(self, src, dst) -> None:
        """Server -> client: parse MSG/HMSG frames and alter the chosen payloads."""
        buf = bytearray()
        try:
            while data := src.recv(65536):
                buf += data
                out = bytearray()
                while True:
                    i = buf.find(b"\r\n")
                    if i < 0:
                        break
                    line = bytes(buf[:i])
                    if line.startswith((b"MSG ", b"HMSG ")):
                        parts = line.split()
                        total = int(parts[-1])
                        hdr = int(parts[-2]) if line.startswith(b"HMSG") else 0
                        end = i + 2 + total + 2
                        if len(buf) < end:
                            break
                        body = bytearray(buf[i + 2 : i + 2 + total])
                        if self.marker in parts[1] and total - hdr > self.offset:
                            body[hdr + self.offset] ^= 0x01
                            self.altered += 1
                        out += line + b"\r\n" + body + b"\r\n"
                        del buf[:end]
                    else:
                        out += buf[: i + 2]
                        del buf[: i + 2]
                if out:
                    dst.sendall(out)
        except OSError:
            pass
        finally:
            _shut_both(src, dst)

    def close(self) -> None:
        self._stop.set()
        self._listener.close()
        for s in self._socks:
            try:
                s.close()
            except OSError:
                pass
