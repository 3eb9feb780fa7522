"""`zsg serve` as the end-to-end tests run it: on a free port, started and waited for until it
says it is ready (shared by the ROS 1 bridge's and the ROS 2 node's tests, which run in
Pythons of their own)."""

from __future__ import annotations

import socket
import subprocess
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(zsg: str, port: int, model: Path) -> subprocess.Popen:
    """`zsg serve` on `port` with `model`, once it has printed `ready`."""
    p = subprocess.Popen([zsg, "serve", "--port", str(port), "--model", str(model)], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    while (line := p.stdout.readline()) and line.strip() != "ready":
        pass
    assert p.poll() is None, "zsg serve did not start"
    return p
