"""Every socket modn opens, made here (the companion's links, the simulated fleet and its
vehicle endpoints, test listeners): non-blocking unless asked, with the options our links
rely on (1 MB UDP buffers for a fleet's bursts, broadcast for a mesh radio's fleet network,
TCP_NODELAY so a MAVLink frame is not held back for the next one). Standard library only,
so the companion's install can use it (docs/architecture.md, "Layers").

A socket that cannot be bound or connected raises ``OSError`` as ``socket`` does; the caller
knows which flag the address came from and turns it into an ``InputError`` naming it.
"""
from __future__ import annotations

import socket

#: receive/send buffer of a UDP socket that carries a whole fleet (the kernel may cap it)
FLEET_BUFFER_BYTES = 1 << 20


def udp_socket(bind: tuple[str, int] | None = None, *, blocking: bool = False, broadcast: bool = False,
               buffer_bytes: int | None = None, timeout: float | None = None) -> socket.socket:
    """A UDP socket, bound to ``bind`` if given (port 0: any free port). ``buffer_bytes`` sets
    SO_RCVBUF and SO_SNDBUF; ``timeout`` makes it blocking with that timeout."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        if broadcast:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        if buffer_bytes is not None:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, buffer_bytes)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, buffer_bytes)
        if bind is not None:
            s.bind(bind)
    except OSError:
        s.close()
        raise
    if timeout is not None:
        s.settimeout(timeout)
    else:
        s.setblocking(blocking)
    return s


def tcp_server(host: str, port: int, backlog: int = 2) -> socket.socket:
    """A non-blocking listening TCP socket (SO_REUSEADDR: a restarted simulator gets its port back)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        s.listen(backlog)
    except OSError:
        s.close()
        raise
    s.setblocking(False)
    return s


def tcp_ready(s: socket.socket) -> socket.socket:
    """A connected TCP socket (dialled or accepted) set up for MAVLink: no Nagle delay, non-blocking."""
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    s.setblocking(False)
    return s


def tcp_connect(hostport: tuple[str, int], timeout: float) -> socket.socket:
    """Dial a TCP server (within ``timeout`` s), ready for MAVLink (:func:`tcp_ready`)."""
    return tcp_ready(socket.create_connection(hostport, timeout=timeout))


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago (tests and one-machine flights pick endpoints with it)."""
    with udp_socket((host, 0)) as s:
        return s.getsockname()[1]
