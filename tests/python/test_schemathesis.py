"""schemathesis (every check) against the OpenAPI document the server serves: generated valid
and invalid requests for every operation, each answer checked against the document (status,
content type, headers, body schema, the one error shape), 405s for the methods a route does not
take, no 5xx. Its configuration (tests/schemathesis/schemathesis.toml) names the two operations
whose input a schema cannot fully describe. `ZSG_SCHEMATHESIS_EXAMPLES` sets the examples per
operation (default 100)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from conftest import ROOT

FIXTURE = ROOT / "target" / "fixture-bundle"


def test_schemathesis_finds_nothing_against_the_served_spec(zsg, tmp_path) -> None:
    serve = [
        str(zsg),
        "serve",
        "--port",
        "0",
        "--model",
        str(FIXTURE),
        "--capture-dir",
        str(tmp_path / "captures"),
        "--finetune-dir",
        str(tmp_path / "jobs"),
        "--train-python",
        str(tmp_path / "no-training-env"),
    ]
    p = subprocess.Popen(serve, stdout=subprocess.PIPE, text=True)
    try:
        addr = p.stdout.readline().split("http://")[1].split()[0]
        while p.stdout.readline().strip() != "ready":
            pass
        st = Path(sys.executable).parent / "st"
        examples = os.environ.get("ZSG_SCHEMATHESIS_EXAMPLES", "100")
        config = ROOT / "tests" / "schemathesis" / "schemathesis.toml"
        base = [str(st), "--no-color", "--config-file", str(config), "run", f"http://{addr}/openapi.json", "--max-examples", examples, "--seed", "1"]
        # Every check on every operation, but negative-data rejection, which runs apart without the
        # two multipart forms: there a field made an empty array is an absent field on the wire, so
        # the request left is valid (schemathesis.toml says more). Checks named on the command line
        # override the configuration file's per-operation switches, hence two runs.
        runs = [
            [*base, "--checks", "all", "--exclude-checks", "negative_data_rejection"],
            [*base, "--checks", "negative_data_rejection", "--exclude-path", "/ground", "--exclude-path", "/captures"],
        ]
        outputs = []
        for args in runs:
            run = subprocess.run(args, capture_output=True, text=True, timeout=600)
            assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]
            outputs.append(run.stdout)
        assert "Tested: 16" in outputs[0], outputs[0][-2000:]
        selected = re.search(r"Operations:\s+(\d+) selected", outputs[1])
        tested = re.search(r"Tested: (\d+)", outputs[1])
        assert selected and tested and int(tested.group(1)) == int(selected.group(1)) >= 10, outputs[1][-2000:]
    finally:
        p.terminate()
        p.wait(timeout=10)
