"""Approximate-time pairing of a camera's colour image, depth image and camera info: a set is
the newest image with the depth and the camera info nearest to it in stamp, each within `slop`
seconds; a set once made, nothing as old is kept. Bounded: each kind keeps its last `keep`."""

from __future__ import annotations

from collections import deque
from typing import Any

KINDS = ("image", "depth", "camera_info")


class Pairing:
    """Messages in, sets out."""

    def __init__(self, slop: float, keep: int = 10) -> None:
        self.slop_ns = int(slop * 1e9)
        self.queues: dict[str, deque[tuple[int, Any]]] = {k: deque(maxlen=keep) for k in KINDS}

    def add(self, kind: str, stamp_ns: int, msg: Any) -> tuple[Any, Any, Any] | None:
        """Adds a message; the set it completes, if it completes one."""
        self.queues[kind].append((stamp_ns, msg))
        if not all(self.queues.values()):
            return None
        stamp, image = max(self.queues["image"], key=lambda m: m[0])
        picked = []
        for other in ("depth", "camera_info"):
            near = min(self.queues[other], key=lambda m: abs(m[0] - stamp))
            if abs(near[0] - stamp) > self.slop_ns:
                return None
            picked.append(near)
        newest = max(stamp, *(s for s, _ in picked))
        for q in self.queues.values():
            while q and q[0][0] <= newest:
                q.popleft()
        return image, picked[0][1], picked[1][1]
