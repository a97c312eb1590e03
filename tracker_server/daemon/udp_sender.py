"""The daemon's UDP socket: sends frame datagrams, never answers one.

Frames are sent from the tracker thread straight after the tracker is done,
one ``sendto`` per subscriber by ``fan_out.FanOut`` (one thread wake-up fewer
than handing each frame to the event loop, which measurably cuts send jitter
on a loaded machine: see docs/daemon.md). The
event loop only drains inbound datagrams: each is read, counted and dropped,
so nothing a spoofed sender puts on this socket can make the daemon send
traffic anywhere. Destinations come only from TCP sessions (session_server).
"""

from __future__ import annotations

import asyncio
import logging
import socket

log = logging.getLogger("tracker_server.udp")

SEND_BUFFER = 1 << 20  # 100 clients x 30 fps x ~60 B is tiny; room for a burst of late frames
RECEIVE_BUFFER = 1 << 16  # inbound traffic is only ever dropped


class FrameSocket:
    """A bound, non-blocking UDP socket; ``sendto`` is safe from any one thread."""

    def __init__(self, host: str):
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        if family == socket.AF_INET6:  # "::" reaches IPv4 clients too, as the TCP side does
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0 if host == "::" else 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        sock.bind((host, 0))
        sock.setblocking(False)
        log.debug(
            "udp socket %s: SO_SNDBUF=%d SO_RCVBUF=%d",
            sock.getsockname(),
            sock.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF),
            sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF),
        )
        self.sock = sock
        self.address: tuple[str, int] = sock.getsockname()[:2]
        self.inbound = 0  # datagrams received (all dropped)
        self.inbound_bytes = 0
        self.send_errors = 0  # kernel refused a datagram (buffer full, unreachable)
        self.sent = 0
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        loop.add_reader(self.sock.fileno(), self._drain)

    def _drain(self) -> None:
        # Never answered: the daemon has nothing to say on UDP to anyone who did not
        # complete a TCP handshake, and a reply could be abused for reflection.
        for _ in range(256):  # bounded, so a flood cannot monopolise the loop
            try:
                data = self.sock.recv(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP error queued on the socket
                self.send_errors += 1
                continue
            self.inbound += 1
            self.inbound_bytes += len(data)

    def sendto(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
            self.sent += 1
        except OSError:
            self.send_errors += 1

    def close(self) -> None:
        if self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(self.sock.fileno())
        self.sock.close()
