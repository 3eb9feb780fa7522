"""What the fleet test runs in place of `python -m zsg_train fewshot` (as ZSG_TRAIN_PYTHON): a job
that takes a few seconds, reads the captures the server handed it, and writes the serving bundle
under a new name as its result, with a report that passes the gate. The fleet's part (one job for
all replicas, its bundle on every replica, rollback everywhere) is what test_fleet.py checks; the
real trainer's job is test_fewshot_job.py's."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path


def main(argv: list[str]) -> None:
    # The server calls `<python> -m zsg_train fewshot --bundle ... --captures ... --work ...`.
    assert argv[:3] == ["-m", "zsg_train", "fewshot"], argv
    p = argparse.ArgumentParser()
    for name in ("--bundle", "--captures", "--work"):
        p.add_argument(name, type=Path, required=True)
    args, _ = p.parse_known_args(argv[3:])
    samples = [line for line in (args.captures / "samples.jsonl").read_text().splitlines() if line.strip()]
    progress = args.work / "progress.json"
    progress.write_text(json.dumps({"stage": "training", "step": 0, "steps": 1}))
    # Who it is and how long it takes, for the test that kills its replica mid-job.
    (args.work / "trainer.pid").write_text(str(os.getpid()))
    time.sleep(float(os.environ.get("STAND_IN_TRAIN_S", "3")))
    tuned = args.work / "bundle"
    shutil.copytree(args.bundle, tuned, ignore=shutil.ignore_patterns("eval"))
    manifest = json.loads((tuned / "manifest.json").read_text())
    manifest["name"] += "-ft"
    (tuned / "manifest.json").write_text(json.dumps(manifest, indent=2))
    report = {"better": True, "bundle": str(tuned), "train_samples": len(samples), "gained": 1, "lost": 0}
    progress.write_text(json.dumps({"stage": "done", "step": 1, "steps": 1, "message": f"better: trained on {len(samples)} captures", "report": report}))


if __name__ == "__main__":
    main(sys.argv[1:])
