"""Three zsg-serve replicas behind HAProxy (Debian's, as a team would run it): health checks on
/readyz, a retry on another replica when a connection fails. Under a steady load of clients one
replica gets SIGTERM (it drains: no request may fail) and, after it is back, another gets
SIGKILL (only the requests in flight on it may fail: each is counted and named, from HAProxy's
own log); both rejoin. A WebSocket stream through the balancer whose replica is killed
reconnects through the balancer and goes on. Prints every count (README, "More than one
replica")."""

from __future__ import annotations

import asyncio
import http.client
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import websockets
from conftest import ROOT

sys.path.insert(0, str(ROOT / "examples"))
import stream_client  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
from zsg_process import free_port, haproxy_config  # noqa: E402

BUNDLE = Path(os.environ.get("ZSG_TEST_BUNDLE", ROOT / "target" / "fixture-bundle"))
FRAME = (ROOT / "tests" / "data" / "clahe" / "scene_320x240_in.png").read_bytes()
CLIENTS = 4


def multipart(query: str) -> tuple[bytes, str]:
    b = "zsgboundary7d1"
    body = (f'--{b}\r\nContent-Disposition: form-data; name="image"; filename="f.png"\r\nContent-Type: image/png\r\n\r\n').encode() + FRAME
    body += f'\r\n--{b}\r\nContent-Disposition: form-data; name="query"\r\n\r\n{query}\r\n--{b}--\r\n'.encode()
    return body, f"multipart/form-data; boundary={b}"


class Replica:
    """One `zsg serve` on a fixed port, restartable."""

    def __init__(self, zsg: Path, name: str, tmp: Path) -> None:
        self.zsg, self.name, self.port, self.tmp = zsg, name, free_port(), tmp
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        args = [str(self.zsg), "serve", "--port", str(self.port), "--model", str(BUNDLE), "--instances", "1", "--threads", "1"]
        env = dict(os.environ, ZSG_CAPTURE_DIR=str(self.tmp / self.name), ZSG_SHUTDOWN_TIMEOUT_S="10")
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
        assert self.proc.stdout is not None
        while (line := self.proc.stdout.readline()) and line.strip() != "ready":
            pass
        assert self.proc.poll() is None, f"{self.name} did not start"

    def stop(self, sig: signal.Signals) -> int:
        assert self.proc is not None
        self.proc.send_signal(sig)
        return self.proc.wait(timeout=30)


@dataclass
class Outcome:
    """One request's fate."""

    client: int
    start: float
    end: float
    status: int | None
    replica: str | None
    error: str | None = None


@dataclass
class Load:
    """Clients posting to the balancer in a loop until stopped."""

    port: int
    outcomes: list[Outcome] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self, client: int) -> None:
        body, ctype = multipart("the square")
        while not self.stop.is_set():
            t0 = time.monotonic()
            try:
                c = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
                c.request("POST", "/ground", body, {"Content-Type": ctype})
                r = c.getresponse()
                text = r.read()
                o = Outcome(client, t0, time.monotonic(), r.status, r.getheader("X-Replica"), None if r.status == 200 else text[:200].decode(errors="replace"))
                c.close()
            except OSError as e:
                o = Outcome(client, t0, time.monotonic(), None, None, repr(e))
            self.outcomes.append(o)

    def between(self, t0: float, t1: float) -> list[Outcome]:
        return [o for o in self.outcomes if t0 <= o.start < t1]


def served_by(load: Load, name: str, timeout: float = 20.0) -> bool:
    """Waits until a request started now is answered by replica `name`."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if any(o.replica == name for o in load.between(t0, time.monotonic())):
            return True
        time.sleep(0.1)
    return False


@pytest.fixture
def cluster(zsg, tmp_path):
    haproxy = shutil.which("haproxy") or "/usr/sbin/haproxy"
    if not Path(haproxy).exists():
        pytest.fail("haproxy is missing: run `make test` (it installs Debian's haproxy when missing) or apt-get install haproxy")
    replicas = [Replica(zsg, f"r{i}", tmp_path) for i in (1, 2, 3)]
    for r in replicas:
        r.start()
    port = free_port()
    cfg = tmp_path / "haproxy.cfg"
    cfg.write_text(haproxy_config(port, servers="\n".join(f"    server {r.name} 127.0.0.1:{r.port} check" for r in replicas)))
    log = open(tmp_path / "haproxy.log", "w")  # closed below
    lb = subprocess.Popen([haproxy, "-db", "-f", str(cfg)], stdout=log, stderr=subprocess.STDOUT)
    for _ in range(100):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            break
        except OSError:
            time.sleep(0.1)
    yield port, replicas, tmp_path / "haproxy.log"
    lb.terminate()
    lb.wait(timeout=10)
    log.close()
    for r in replicas:
        if r.proc and r.proc.poll() is None:
            r.proc.kill()
            r.proc.wait()


def test_sigterm_loses_nothing_sigkill_only_what_was_in_flight_and_replicas_rejoin(cluster) -> None:
    port, (r1, r2, r3), log = cluster
    load = Load(port)
    threads = [threading.Thread(target=load.run, args=(i,)) for i in range(CLIENTS)]
    for t in threads:
        t.start()
    try:
        time.sleep(2.0)
        assert {o.replica for o in load.outcomes if o.status == 200} == {"r1", "r2", "r3"}, "every replica serves"
        # SIGTERM: r1 drains; nothing fails.
        t_term = time.monotonic()
        assert r1.stop(signal.SIGTERM) == 0
        time.sleep(1.0)
        r1.start()
        assert served_by(load, "r1"), "r1 rejoined"
        t_back = time.monotonic()
        term = load.between(t_term, t_back)
        assert term and all(o.status == 200 for o in term), [o for o in term if o.status != 200]
        # SIGKILL: r2 dies with requests in flight.
        time.sleep(1.0)
        t_kill = time.monotonic()
        r2.stop(signal.SIGKILL)
        # A dying process still accepts connections into its backlog until it is gone (long, on
        # a loaded machine): those are in flight on it too.
        t_gone = time.monotonic()
        time.sleep(1.0)
        r2.start()
        assert served_by(load, "r2"), "r2 rejoined"
        t_back2 = time.monotonic()
        time.sleep(1.0)
    finally:
        load.stop.set()
        for t in threads:
            t.join()
    kill = load.between(t_kill - 1.0, t_back2)
    failed = [o for o in kill if o.status != 200]
    # Only requests in flight on r2 as it died: at most one per client, each begun before it was gone.
    assert len(failed) <= CLIENTS and all(o.start <= t_gone + 0.05 and o.end >= t_kill - 0.05 for o in failed), (t_kill, t_gone, failed)
    lines = [line.strip() for line in log.read_text().splitlines()]
    named = [line for line in lines if "replicas/r2" in line and (" 502 " in line or " 503 " in line or "SH--" in line or "SD--" in line)]
    assert len(named) >= len(failed), f"each failure is in HAProxy's log naming r2: {named}"
    after = [o for o in load.outcomes if o.start >= t_back2]
    assert after and all(o.status == 200 for o in after)
    assert {o.replica for o in after} == {"r1", "r2", "r3"}, "all three serve again"
    total = len(load.outcomes)
    print(
        f"\n{total} requests from {CLIENTS} clients through HAProxy: SIGTERM of r1 -> {len(term)} requests while it drained and rejoined, 0 failed; "
        f"SIGKILL of r2 -> {len(kill)} requests around it, {len(failed)} failed (in flight on r2): "
        + "; ".join(f"client {o.client} {o.status or o.error} after {o.end - o.start:.2f} s" for o in failed)
        + f"; HAProxy logged: {named}"
    )


async def _stream_through(port: int, replicas: list[Replica]) -> list[str]:
    """Streams frames through the balancer; kills the replica serving the stream; reconnects."""
    seen: list[str] = []
    killed = None
    results_after = 0
    for attempt in range(10):
        try:
            async with websockets.connect(f"ws://127.0.0.1:{port}/ws", max_size=None) as ws:
                replica = ws.response.headers.get("X-Replica")
                seen.append(replica)
                assert json.loads(await ws.recv())["type"] == "hello"
                await ws.send(json.dumps({"type": "config", "query": "the square"}))
                assert json.loads(await ws.recv())["type"] == "config"
                for i in range(20):
                    await ws.send(stream_client.frame_message(i, FRAME, 1, b"", 0))
                    m = json.loads(await asyncio.wait_for(ws.recv(), 10))
                    assert m["type"] == "result", m
                    if killed is not None:
                        results_after += 1
                    if i == 5 and killed is None:
                        killed = next(r for r in replicas if r.name == replica)
                        killed.stop(signal.SIGKILL)
                if killed is not None and results_after >= 10:
                    return seen
        except (TimeoutError, websockets.ConnectionClosed, OSError):
            await asyncio.sleep(0.2 * (attempt + 1))
    raise AssertionError(f"the stream did not go on after its replica was killed: {seen}")


def test_a_stream_whose_replica_is_killed_reconnects_through_the_balancer(cluster) -> None:
    port, replicas, _ = cluster
    seen = asyncio.run(_stream_through(port, replicas))
    assert len(seen) >= 2 and seen[-1] != seen[0], seen
    print(f"\nstream through HAProxy: on {seen[0]}, killed, reconnected on {seen[-1]} ({len(seen)} connections)")
