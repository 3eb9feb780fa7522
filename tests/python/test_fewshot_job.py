"""The few-shot loop end to end with the real trainer: 16 samples captured over HTTP and 4 over
the WebSocket stream, a fine-tuning job followed to its report (accuracy before and after,
queries gained and lost) and its swap, while a client keeps asking: no request fails, and the
answers after the swap carry the new version.

So that the swap is what a few CPU steps reliably earn, the captures are 20 queries of the
style the default model never saw (`floor`) that it answers wrongly, and the job checks on
those same captures (`holdout`: the capture set): a few steps learn some of them, and the job
must see that, deploy, and swap. What fine-tuning is worth on queries it did not train on is
measured in the README, not here."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
import time
import urllib.request

import websockets
from conftest import ROOT, run

sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
import stream_client  # noqa: E402
import zsg_client  # noqa: E402


def call(url: str, method: str = "GET", body: dict | None = None) -> dict:
    req = urllib.request.Request(url, method=method, data=None if body is None else json.dumps(body).encode(), headers={"content-type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read())


def iou(a: list[float], b: list[float]) -> float:
    ix, iy = max(0.0, min(a[2], b[2]) - max(a[0], b[0])), max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix * iy
    return ix * iy / union if union > 0 else 0.0


def wrongly_answered(base: str, data, samples: list[dict], count: int) -> list[dict]:
    """The first `count` single-object queries the serving model gets wrong (IoU < 0.5)."""
    wrong = []
    for s in samples:
        if len(s["boxes"]) != 1:
            continue
        out = subprocess.run(["curl", "-sS", "-F", f"image=@{data / s['image']}", "-F", f"query={s['query']}", "-F", "min_confidence=0", f"{base}/ground"], check=True, capture_output=True)
        boxes = json.loads(out.stdout)["boxes"]
        if not boxes or iou([boxes[0][k] for k in ("x1", "y1", "x2", "y2")], s["boxes"][0]) < 0.5:
            wrong.append(s)
            if len(wrong) == count:
                return wrong
    raise AssertionError(f"only {len(wrong)} wrongly answered queries among {len(samples)}")


def test_captures_a_job_its_report_and_its_swap_under_continuous_requests(zsg, tmp_path) -> None:
    data = tmp_path / "scenes"
    run(zsg, "synth", "--out", data, "--scenes", "120", "--seed", "4242", "--styles", "floor")
    all_samples = [json.loads(line) for line in (data / "samples.jsonl").read_text().splitlines()]
    captures = tmp_path / "captures"
    serve = [str(zsg), "serve", "--port", "0", "--model", str(ROOT / "models" / "zsg-lite-synth"), "--capture-dir", str(captures), "--finetune-dir", str(tmp_path / "jobs")]
    p = subprocess.Popen(serve, stdout=subprocess.PIPE, text=True)
    try:
        addr = p.stdout.readline().split("http://")[1].split()[0]
        while p.stdout.readline().strip() != "ready":
            pass
        base = f"http://{addr}"
        samples = wrongly_answered(base, data, all_samples, 20)
        client = zsg_client.Client(base)
        for s in samples[:16]:
            assert client.capture(data / s["image"], s["query"], s["boxes"]).id.startswith("cap-")

        async def over_the_stream() -> None:
            async with websockets.connect(f"ws://{addr}/ws") as ws:
                await ws.recv()
                await ws.send(json.dumps({"type": "config", "mode": "on_query"}))
                await ws.recv()
                for i, s in enumerate(samples[16:20]):
                    await ws.send(stream_client.frame_message(i, (data / s["image"]).read_bytes(), 1, b"", 0))
                    await ws.send(json.dumps({"type": "capture", "query": s["query"], "boxes": s["boxes"]}))
                    got = json.loads(await asyncio.wait_for(ws.recv(), 10))
                    assert got["type"] == "captured", got

        asyncio.run(over_the_stream())
        assert client.captures().count == 20
        old = call(f"{base}/info")["model"]
        answers: list[tuple[int, str]] = []
        stop = threading.Event()

        def ask() -> None:
            frame = data / samples[0]["image"]
            while not stop.is_set():
                out = subprocess.run(["curl", "-sS", "-o", "-", "-w", "\n%{http_code}", "-F", f"image=@{frame}", "-F", "query=the mug", f"{base}/ground"], capture_output=True, text=True)
                body, code = out.stdout.rsplit("\n", 1)
                answers.append((int(code), json.loads(body).get("model", "") if code == "200" else body))
                # A robot's pace (about ten a second), not a loop that takes the job's cores.
                stop.wait(0.1)

        asker = threading.Thread(target=ask)
        asker.start()
        # Through the client: it follows the job and shows each status to the callback.
        seen: list[zsg_client.JobStatus] = []
        done = client.finetune(steps=6, replay_scenes=10, holdout=str(captures), progress=seen.append, poll=1.0)
        assert seen[0].state == "running" and seen[-1] == done
        stages = {(j.progress or {}).get("stage") for j in seen}
        job = call(f"{base}/finetune")
        time.sleep(1)
        stop.set()
        asker.join()
        assert job["state"] == "deployed", job
        assert "training" in stages, stages
        report = job["progress"]["report"]
        assert report["n"] == 20 and {"before", "after", "gained", "lost", "p_value"} <= report.keys(), report
        assert report["gained"] > report["lost"], report
        assert report["calibration"].startswith("carried from"), report
        assert all(code == 200 for code, _ in answers), [a for a in answers if a[0] != 200]
        assert answers[0][1] == old and answers[-1][1] == job["new_model"] != old
        assert call(f"{base}/info")["model"] == job["new_model"]
        # Back, and forth again by name, through the client.
        assert client.rollback().model == old
        assert client.reload(job["progress"]["report"]["bundle"]).model == job["new_model"]
    finally:
        p.terminate()
        p.wait(timeout=10)
