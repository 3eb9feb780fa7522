"""`zsg serve` as the end-to-end tests run it: on a free port, started and waited for until it
says it is ready (shared by the ROS 1 bridge's and the ROS 2 node's tests, which run in
Pythons of their own); and the HAProxy in front of several (the replica and fleet tests)."""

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


# Round-robin over the replicas, each checked on /readyz every 250 ms, a request whose connection
# fails sent to another, the replica that answered named in `X-Replica`, the log on stdout.
HAPROXY_CFG = """
global
    log stdout format raw local0
    maxconn 4096
defaults
    mode http
    log global
    option httplog
    timeout connect 1s
    timeout client 30s
    timeout server 30s
    timeout tunnel 1h
    retries 3
    option redispatch 1
    retry-on conn-failure empty-response
    option http-server-close
frontend zsg
    bind 127.0.0.1:{port}
    default_backend replicas
backend replicas
    balance roundrobin
    option httpchk GET /readyz
    http-check expect status 200
    default-server inter 250ms fall 1 rise 2
    http-response set-header X-Replica %s
{servers}
"""


def haproxy_config(port: int, servers: str) -> str:
    """HAProxy's configuration: listening on `port`, balancing the `server` lines `servers`."""
    return HAPROXY_CFG.format(port=port, servers=servers)
