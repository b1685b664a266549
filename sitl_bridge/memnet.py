"""An in-memory datagram network: the fleet's and the companions' sockets in one process.

Datagrams are delivered whole, in the order sent, to whatever endpoint is bound at the
address (nothing bound: lost, as UDP is). Loss, delay and duplication stay the fleet's
fault model's (sitl_bridge/faults.py), so a flight over it is deterministic. Used with a
manual clock to fly the fleet and its companions step by step (docs/sitl.md, "Simulated time").
"""
from __future__ import annotations

from collections import deque


class MemoryNet:
    """Datagrams between in-process endpoints, delivered in the order sent."""

    def __init__(self) -> None:
        self.queues: dict[tuple[str, int], deque] = {}

    def endpoint(self, address: tuple[str, int]) -> "MemorySocket":
        address = (address[0], int(address[1]))
        if address in self.queues:
            raise ValueError(f"{address} is already bound in this memory network")
        self.queues[address] = deque()
        return MemorySocket(self, address)

    def inject(self, data: bytes, to: tuple[str, int], source: tuple[str, int] = ("127.0.0.9", 9)) -> None:
        """A datagram from a stranger (noise, a replay, a spoofer)."""
        q = self.queues.get((to[0], int(to[1])))
        if q is not None:
            q.append((bytes(data), source))


class MemorySocket:
    """The part of a non-blocking UDP socket the fleet and the link use."""

    def __init__(self, net: MemoryNet, address: tuple[str, int]) -> None:
        self.net, self.address, self.closed = net, address, False

    def sendto(self, data: bytes, address) -> int:
        q = self.net.queues.get((address[0], int(address[1])))
        if q is not None and not self.closed:  # nobody bound there: lost, as UDP is
            q.append((bytes(data), self.address))
        return len(data)

    def recvfrom(self, _bufsize: int = 65535):
        q = self.net.queues.get(self.address)
        if self.closed or not q:
            raise BlockingIOError
        return q.popleft()

    def getsockname(self) -> tuple[str, int]:
        return self.address

    def pending(self) -> int:
        return len(self.net.queues.get(self.address, ()))

    def close(self) -> None:
        self.closed = True
        self.net.queues.pop(self.address, None)
