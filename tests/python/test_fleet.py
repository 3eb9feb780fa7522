"""Three replicas of the default bundle sharing one PostgreSQL (Debian's server, a private cluster
started for the test) behind HAProxy, as `deploy/` runs them: a capture taught through one is
used by the other two within a second, and its deletion likewise, a hundred times in a row; one
fine-tuning job for the fleet, its bundle served by every replica after its gate, a rollback
through another replica reaching all; the database stopped under a steady load of groundings
(none may fail; teaching answers 503 with its JSON error) and started again (everything resumes
without a restart, no acknowledged capture is missing). Prints every count (README, "Several
replicas")."""

from __future__ import annotations

import glob
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from zsg_process import free_port, haproxy_config  # noqa: E402

BUNDLE = ROOT / "models" / "zsg-lite-synth"
PHOTO = ROOT / "tests" / "data" / "real_photos" / "val" / "rgb"
# A flag no part of the bundle knows (tests/data/real_photos/val/samples.jsonl, real-grace_hopper-4).
FLAG_FRAME = (PHOTO / "grace_hopper.jpg").read_bytes()
FLAG_BOX = [0.0, 0.0, 182.0, 380.0]
LOAD_FRAME = (PHOTO / "dog.jpg").read_bytes()


def postgres_bin() -> Path:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(Path(p).parts[4]))
    if not found:
        pytest.fail("PostgreSQL is not installed: `make test` installs Debian's postgresql package (sudo apt-get install postgresql)")
    return Path(found[-1]).parent


class Postgres:
    """A private PostgreSQL cluster in a temporary directory, stoppable and startable."""

    def __init__(self, password: str | None = None) -> None:
        self.bin, self.port = postgres_bin(), free_port()
        self.dir = Path(tempfile.mkdtemp(prefix="zsg-pg-"))
        # The server refuses to run as root: it runs as Debian's postgres user then.
        self.as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
        if self.as_user:
            shutil.chown(self.dir, "postgres")
        if password is None:
            self.pg(["initdb", "-D", str(self.dir / "data"), "-A", "trust", "-U", "zsg"])
        else:
            (self.dir / "pw").write_text(password)
            if self.as_user:
                shutil.chown(self.dir / "pw", "postgres")
            self.pg(["initdb", "-D", str(self.dir / "data"), "-A", "scram-sha-256", "-U", "zsg", f"--pwfile={self.dir / 'pw'}"])
        self.url = f"postgres://zsg{'' if password is None else ':' + password}@127.0.0.1:{self.port}/postgres"

    def pg(self, args: list[str]) -> None:
        subprocess.run([*self.as_user, str(self.bin / args[0]), *args[1:]], check=True, capture_output=True)

    def start(self) -> None:
        opts = f"-k {self.dir} -p {self.port} -h 127.0.0.1"
        self.pg(["pg_ctl", "-D", str(self.dir / "data"), "-o", opts, "-l", str(self.dir / "log.txt"), "-w", "start"])

    def stop(self) -> None:
        self.pg(["pg_ctl", "-D", str(self.dir / "data"), "-m", "fast", "-w", "stop"])

    def remove(self) -> None:
        try:
            self.stop()
        except subprocess.CalledProcessError:
            pass
        shutil.rmtree(self.dir, ignore_errors=True)


def call(port: int, method: str, path: str, body: bytes | None = None, ctype: str | None = None, timeout: float = 30) -> tuple[int, dict, dict]:
    """(status, JSON body, headers) of one request."""
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", method=method, data=body, headers={"Content-Type": ctype} if ctype else {})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            raw, status, headers = r.read(), r.status, {k.lower(): v for k, v in r.headers.items()}
    except urllib.error.HTTPError as e:
        raw, status, headers = e.read(), e.code, {k.lower(): v for k, v in e.headers.items()}
    return status, (json.loads(raw) if raw else {}), headers


def form(fields: dict[str, str], image: bytes) -> tuple[bytes, str]:
    b = "zsgfleet8c2"
    out = f'--{b}\r\nContent-Disposition: form-data; name="image"; filename="f.jpg"\r\nContent-Type: image/jpeg\r\n\r\n'.encode() + image
    for k, v in fields.items():
        out += f'\r\n--{b}\r\nContent-Disposition: form-data; name="{k}"\r\n\r\n{v}'.encode()
    return out + f"\r\n--{b}--\r\n".encode(), f"multipart/form-data; boundary={b}"


def ground(port: int, query: str, image: bytes = FLAG_FRAME) -> tuple[int, dict, dict]:
    return call(port, "POST", "/ground", *form({"query": query}, image))


def teach(port: int) -> tuple[int, dict, dict]:
    return call(port, "POST", "/captures", *form({"query": "the flag", "boxes": json.dumps([FLAG_BOX])}, FLAG_FRAME))


def knows_flag(port: int) -> bool:
    status, a, _ = ground(port, "the flag")
    assert status == 200, a
    return a["route"] == "prototype" and a["found"]


def answers(port: int) -> bool:
    try:
        return call(port, "GET", "/readyz", timeout=2)[0] == 200
    except OSError:
        return False


def within(seconds: float, check) -> float | None:
    """Seconds until `check()` holds, or None if it did not within `seconds`."""
    t0 = time.monotonic()
    if check():
        return 0.0
    while True:
        if check():
            return time.monotonic() - t0
        if time.monotonic() - t0 > seconds:
            return None
        time.sleep(0.01)


class Replica:
    """One `zsg serve` of the fleet."""

    def __init__(self, zsg: Path, name: str, tmp: Path, url: str, trainer: Path) -> None:
        self.zsg, self.name, self.port, self.tmp, self.url, self.trainer = zsg, name, free_port(), tmp / name, url, trainer
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        env = dict(
            os.environ,
            ZSG_DATABASE_URL=self.url,
            ZSG_REPLICA_NAME=self.name,
            ZSG_CAPTURE_DIR=str(self.tmp / "captures"),
            ZSG_FINETUNE_DIR=str(self.tmp / "finetune"),
            ZSG_TRAIN_PYTHON=str(self.trainer),
            ZSG_SHUTDOWN_TIMEOUT_S="10",
        )
        args = [str(self.zsg), "serve", "--port", str(self.port), "--model", str(BUNDLE), "--instances", "1", "--threads", "1"]
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=open(self.tmp.with_suffix(".log"), "w"), env=env)

    def warmed(self) -> bool:
        """Listening with its model warmed (ready, or waiting only for the store)."""
        try:
            status, body, _ = call(self.port, "GET", "/readyz", timeout=2)
        except OSError:
            return False
        return status == 200 or "caught up" in body.get("error", "")

    def ready(self) -> bool:
        return answers(self.port)

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(timeout=30)


@dataclass
class Fleet:
    db: Postgres
    replicas: list[Replica]
    balancer: int
    haproxy: subprocess.Popen


@pytest.fixture(scope="module")
def fleet(zsg, tmp_path_factory):
    haproxy = shutil.which("haproxy") or "/usr/sbin/haproxy"
    tmp = tmp_path_factory.mktemp("fleet")
    trainer = tmp / "train-python"
    trainer.write_text(f'#!/bin/sh\nexec "{sys.executable}" "{ROOT / "tests" / "python" / "stand_in_trainer.py"}" "$@"\n')
    trainer.chmod(0o755)
    db = Postgres()
    db.start()
    replicas = [Replica(zsg, name, tmp, db.url, trainer) for name in ("a", "b", "c")]
    for r in replicas:
        r.tmp.mkdir()
        r.start()
    assert within(120, lambda: all(r.ready() for r in replicas)) is not None, "the replicas did not become ready"
    port = free_port()
    servers = "\n".join(f"    server {r.name} 127.0.0.1:{r.port} check" for r in replicas)
    (tmp / "haproxy.cfg").write_text(haproxy_config(port, servers))
    proxy = subprocess.Popen([haproxy, "-f", str(tmp / "haproxy.cfg")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert within(10, lambda: answers(port)) is not None
    yield Fleet(db, replicas, port, proxy)
    proxy.terminate()
    for r in replicas:
        r.stop()
    db.remove()


def by_name(fleet: Fleet, name: str) -> Replica:
    return next(r for r in fleet.replicas if r.name == name)


def test_a_capture_taught_through_one_replica_is_used_by_the_others_within_a_second_and_so_is_its_deletion(fleet) -> None:
    for r in fleet.replicas:
        assert not knows_flag(r.port), f"{r.name} knows the flag before it was taught"
        status, body, _ = call(r.port, "GET", "/readyz")
        assert (status, body["store"]["state"], body["store"]["caught_up"]) == (200, "current", True), body
    taught_in, forgotten_in, teachers = [], [], []
    for _ in range(100):
        status, captured, headers = teach(fleet.balancer)
        assert status == 201 and captured["taught"] == "flag", captured
        teacher = headers["x-replica"]
        teachers.append(teacher)
        others = [r for r in fleet.replicas if r.name != teacher]
        for r in others:
            took = within(1.0, lambda r=r: knows_flag(r.port))
            assert took is not None, f"{r.name} did not use the capture taught through {teacher} within 1 s"
            taught_in.append(took)
        status, _, headers = call(fleet.balancer, "DELETE", f"/captures/{captured['id']}")
        assert status == 204
        deleter = headers["x-replica"]
        for r in (r for r in fleet.replicas if r.name != deleter):
            took = within(1.0, lambda r=r: not knows_flag(r.port))
            assert took is not None, f"{r.name} still used a capture deleted through {deleter} after 1 s"
            forgotten_in.append(took)
    # Round-robin: each replica took its share of the teaching.
    assert {teachers.count(n) for n in "abc"} <= set(range(25, 43)), teachers
    for what, took in (("taught", taught_in), ("deleted", forgotten_in)):
        later = [t for t in took if t > 0]
        rest = f"the others within {max(later) * 1000:.0f} ms (median {statistics.median(later) * 1000:.0f} ms)" if later else "all of them"
        print(f"fleet: {what} through one replica: {len(took) - len(later)} of {len(took)} other replicas' first answers after the acknowledgement showed it; {rest}")
    status, listed, _ = call(fleet.balancer, "GET", "/captures")
    assert (status, listed["count"]) == (200, 0), listed


def test_one_finetune_job_runs_for_the_fleet_its_bundle_reaches_every_replica_and_a_rollback_does_too(fleet) -> None:
    a, b, c = (by_name(fleet, n) for n in "abc")
    for _ in range(3):
        assert teach(fleet.balancer)[0] == 201
    before = {r.name: call(r.port, "GET", "/info")[1]["model"] for r in fleet.replicas}
    assert len(set(before.values())) == 1, before
    status, job, _ = call(a.port, "POST", "/finetune", b"{}", "application/json")
    assert status == 202, job
    # While it runs, no other replica (nor the same one) starts another.
    for r in (b, c, a):
        status, refused, _ = call(r.port, "POST", "/finetune", b"{}", "application/json")
        assert (status, refused["error_type"]) == (409, "job_running"), refused
    assert "replica a" in call(b.port, "POST", "/finetune", b"{}", "application/json")[1]["error"]
    done = None
    for _ in range(120):
        done = call(a.port, "GET", "/finetune")[1]
        if done["state"] != "running":
            break
        time.sleep(0.5)
    assert done is not None and done["state"] == "deployed", done
    new = done["new_model"]
    assert new != before["a"] and new.startswith("zsg-lite-synth-ft@"), done
    took = within(30, lambda: all(call(r.port, "GET", "/info")[1]["model"] == new for r in fleet.replicas))
    assert took is not None, {r.name: call(r.port, "GET", "/info")[1]["model"] for r in fleet.replicas}
    print(f"fleet: a job through a trained on 3 captures; {new} served by b and c {took:.1f} s after a deployed it")
    # The job's lock is let go with it: another job may start through another replica.
    assert call(b.port, "POST", "/finetune", b"{}", "application/json")[0] == 202
    assert within(60, lambda: call(b.port, "GET", "/finetune")[1]["state"] != "running") is not None
    newer = call(b.port, "GET", "/finetune")[1]["new_model"]
    assert within(30, lambda: all(call(r.port, "GET", "/info")[1]["model"] == newer for r in fleet.replicas)) is not None
    # A rollback through c goes back one bundle, on every replica.
    status, info, _ = call(c.port, "POST", "/model/rollback", b"", "application/json")
    assert (status, info.get("model")) == (200, new), info
    took = within(30, lambda: all(call(r.port, "GET", "/info")[1]["model"] == new for r in fleet.replicas))
    assert took is not None, "the rollback through c did not reach a and b"
    print(f"fleet: rolled back through c to {new}; a and b served it {took:.1f} s later")
    status, listed, _ = call(fleet.balancer, "GET", "/captures")
    for s in listed["samples"]:
        assert call(fleet.balancer, "DELETE", f"/captures/{s['id']}")[0] == 204


def test_a_replica_killed_mid_job_takes_its_trainer_with_it_and_the_fleet_can_start_another_at_once(fleet) -> None:
    a, b = by_name(fleet, "a"), by_name(fleet, "b")
    for _ in range(3):
        assert teach(fleet.balancer)[0] == 201
    wrapper = a.trainer.read_text()
    # This job trains for a minute: long enough that only its replica's death can end it in time.
    a.trainer.write_text(wrapper.replace("exec ", "STAND_IN_TRAIN_S=60 exec ", 1))
    try:
        status, job, _ = call(a.port, "POST", "/finetune", b"{}", "application/json")
        assert status == 202, job
        pid_file = Path(job["dir"]) / "trainer.pid"
        assert within(30, pid_file.exists) is not None, "the stand-in trainer did not start"
        time.sleep(0.2)
        pid = int(pid_file.read_text())

        def alive() -> bool:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return False
            # A zombie has died; only its parent has not looked yet.
            return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"

        assert alive()
        assert a.proc is not None
        a.proc.kill()
        a.proc.wait(timeout=10)
        a.trainer.write_text(wrapper)  # the next job trains as long as usual
        gone = within(5, lambda: not alive())
        assert gone is not None, f"the trainer (pid {pid}) outlived its replica, killed with SIGKILL"
        # The job's lock went with the replica's connection: another replica starts one now.
        status, other, _ = call(b.port, "POST", "/finetune", b"{}", "application/json")
        assert status == 202, other
        print(f"fleet: a replica killed mid-job; its trainer gone {gone:.2f} s later, and b started the next job at once")
    finally:
        a.trainer.write_text(wrapper)
    assert within(60, lambda: call(b.port, "GET", "/finetune")[1]["state"] != "running") is not None
    a.start()
    assert within(120, a.ready) is not None, "the killed replica did not come back"
    status, listed, _ = call(fleet.balancer, "GET", "/captures")
    for s in listed["samples"]:
        assert call(fleet.balancer, "DELETE", f"/captures/{s['id']}")[0] == 204


def test_a_wrong_password_or_a_missing_database_says_what_postgresql_said_and_what_to_fix(zsg, tmp_path) -> None:
    trainer = tmp_path / "no-trainer"
    db = Postgres(password="right-one")
    db.start()
    try:
        cases = {
            "wrong password": (db.url.replace("right-one", "wrong-one"), ["password authentication failed", "28P01", "ZSG_DATABASE_URL"]),
            "missing database": (db.url.replace("/postgres", "/no_such_db"), ["does not exist", "3D000", "createdb"]),
            "missing role": (db.url.replace("zsg:right-one", "nobody:right-one"), ['password authentication failed for user "nobody"', "createuser"]),
        }
        for case, (url, said) in cases.items():
            r = Replica(zsg, case.replace(" ", "-"), tmp_path, url, trainer)
            r.tmp.mkdir()
            r.start()
            try:
                assert within(120, r.warmed) is not None, f"{case}: the replica did not start"
                body: dict = {}

                def refused(r: Replica = r) -> bool:
                    nonlocal body
                    status, body, _ = call(r.port, "GET", "/readyz")
                    return status == 503 and body.get("store", {}).get("state") == "misconfigured"

                assert within(20, refused) is not None, f"{case}: {body}"
                assert all(s in body["store"]["error"] for s in said), f"{case}: {body}"
                assert "db error" not in body["error"] and "a bug" not in body["error"], f"{case}: {body}"
                status, cap, _ = teach(r.port)
                assert (status, cap["error_type"]) == (503, "store_unavailable") and all(s in cap["error"] for s in said), f"{case}: {cap}"
                print(f"fleet: {case}: /readyz says {body['store']['error'][:160]}")
            finally:
                r.stop()
            log = r.tmp.with_suffix(".log").read_text()
            assert log.count("turns this replica away") == 1, f"{case}: the refusal is said once, not at every retry:\n{log[-2000:]}"
    finally:
        db.remove()


@dataclass
class Load:
    """Groundings through the balancer at a steady rate until stopped."""

    port: int
    per_s: float = 20.0
    outcomes: list[tuple[float, int | None, str]] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        body, ctype = form({"query": "the dog"}, LOAD_FRAME)
        next_at = time.monotonic()
        while not self.stop.is_set():
            threading.Thread(target=self.one, args=(body, ctype), daemon=True).start()
            next_at += 1 / self.per_s
            time.sleep(max(0.0, next_at - time.monotonic()))

    def one(self, body: bytes, ctype: str) -> None:
        t0 = time.monotonic()
        try:
            status, a, _ = call(self.port, "POST", "/ground", body, ctype)
            self.outcomes.append((t0, status, "" if status == 200 else json.dumps(a)[:200]))
        except OSError as e:
            self.outcomes.append((t0, None, repr(e)))


def test_the_database_stopped_under_load_fails_no_grounding_refuses_teaching_clearly_and_everything_resumes(fleet) -> None:
    load = Load(fleet.balancer)
    driver = threading.Thread(target=load.run, daemon=True)
    driver.start()
    acknowledged, refused = [], []

    def teach_now() -> None:
        status, body, _ = teach(fleet.balancer)
        if status == 201:
            acknowledged.append(body["id"])
        else:
            assert (status, body["error_type"]) == (503, "store_unavailable"), body
            assert "PostgreSQL" in body["error"] and "grounding goes on" in body["error"], body
            refused.append(body)

    for _ in range(3):
        teach_now()
        time.sleep(0.3)
    fleet.db.stop()
    stopped = time.monotonic()
    for _ in range(6):
        teach_now()
        time.sleep(0.5)
    for r in fleet.replicas:
        status, body, _ = call(r.port, "GET", "/readyz")
        assert (status, body["store"]["state"]) == (200, "unreachable"), body
    status, body, _ = call(fleet.balancer, "POST", "/model/rollback", b"", "application/json")
    assert (status, body["error_type"]) == (503, "store_unavailable"), body
    # A replica that starts while the store is away takes no traffic until it has read it.
    late = by_name(fleet, "c")
    late.stop()
    late.start()
    assert within(60, late.warmed) is not None, "the late replica did not start"
    status, body, _ = call(late.port, "GET", "/readyz")
    assert (status, body["error_type"]) == (503, "not_ready") and "caught up" in body["error"], body
    assert body["store"]["state"] in ("unreachable", "catching_up") and not body["store"]["caught_up"], body
    fleet.db.start()
    restarted = time.monotonic()
    back = within(30, lambda: teach(fleet.balancer)[0] == 201)
    assert back is not None, "teaching did not come back after the database did"
    acknowledged.append(call(fleet.balancer, "GET", "/captures")[1]["samples"][-1]["id"])
    assert within(30, lambda: all(r.ready() and call(r.port, "GET", "/readyz")[1]["store"]["state"] == "current" for r in fleet.replicas)) is not None
    for r in fleet.replicas:
        assert within(1.0, lambda r=r: knows_flag(r.port)) is not None, f"{r.name} does not use what was taught after the database came back"
    time.sleep(1.0)
    load.stop.set()
    driver.join()
    time.sleep(1.0)
    failed = [o for o in load.outcomes if o[1] != 200]
    during = [o for o in load.outcomes if stopped <= o[0] < restarted]
    stored = {s["id"] for s in call(fleet.balancer, "GET", "/captures")[1]["samples"]}
    print(f"fleet: {len(load.outcomes)} groundings at 20/s, {len(during)} while the database was down: {len(failed)} failed")
    print(f"fleet: teaching while it was down: {len(refused)} answered 503 store_unavailable; {len(acknowledged)} acknowledged, {len(set(acknowledged) - stored)} missing afterwards")
    assert not failed, failed[:5]
    assert len(during) >= 40 and refused, (len(during), len(refused))
    assert set(acknowledged) <= stored, set(acknowledged) - stored
