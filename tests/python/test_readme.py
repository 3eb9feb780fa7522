"""Every shell example of the user docs runs as written: each ```sh block of README.md,
training/README.md's excepted (long trainings), is run line by line against a server of the
default model, in a scratch directory standing in for /tmp, and must succeed; where a ```json
block shows the answer, the real answer has its shape (the same keys, nested the same way).

Only the spellings that tie an example to a machine are rewritten: `localhost:8080` to the test
server's address, `/tmp/` to the scratch directory, `./target/release/zsg` and
`$(make -s test-python)` to the binary and Python under test. `make run` and `make test` (the
two commands) are what CI itself runs, so blocks of them are skipped. Examples for machines
this one is not — Docker, a Kubernetes cluster, a catkin workspace — are ```bash blocks, not
run here: their parts are tested by tools/container/test.sh (the image), test_k8s.py (the
manifests) and ros/zsg_ros/test (the node)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

DOCS = [ROOT / "README.md"]
BLOCK = re.compile(r"```(\w*)\n(.*?)```", re.S)


def blocks(text: str) -> list[tuple[str, str | None]]:
    """(shell block, the JSON block that follows it, if any) for each ```sh block."""
    found = [(m.group(1), m.group(2)) for m in BLOCK.finditer(text)]
    out = []
    for i, (lang, body) in enumerate(found):
        if lang == "sh":
            following = found[i + 1][1] if i + 1 < len(found) and found[i + 1][0] == "json" else None
            out.append((body, following))
    return out


def commands(block: str) -> list[str]:
    """The block's commands: comments dropped, backslash continuations joined."""
    out, current = [], ""
    for line in block.splitlines():
        if not current and (not line.strip() or line.lstrip().startswith("#")):
            continue
        current += line.rstrip("\\").rstrip() + " " if line.endswith("\\") else line
        if not line.endswith("\\"):
            out.append(current.strip())
            current = ""
    return out


def shape(v):
    """Keys and nesting of a JSON value, without the values."""
    if isinstance(v, dict):
        return {k: shape(x) for k, x in v.items()}
    if isinstance(v, list):
        return [shape(v[0])] if v else []
    return type(v).__name__ if not isinstance(v, int | float) else "number"


def rewrite(cmd: str, addr: str, scratch: Path, zsg: Path) -> str:
    cmd = cmd.replace("localhost:8080", addr).replace("/tmp/", f"{scratch}/")
    cmd = cmd.replace("./target/release/zsg", str(zsg)).replace("$(make -s test-python)", sys.executable)
    return cmd.replace("examples/", f"{ROOT}/examples/")


@pytest.fixture(scope="module")
def server(zsg):
    p = subprocess.Popen([str(zsg), "serve", "--port", "0", "--model", str(ROOT / "models" / "zsg-lite-synth")], stdout=subprocess.PIPE, text=True)
    addr = p.stdout.readline().split("http://")[1].split()[0]
    while p.stdout.readline().strip() != "ready":
        pass
    yield addr
    p.terminate()
    p.wait(timeout=10)


def run_block(block: str, shown: str | None, addr: str, scratch: Path, zsg: Path) -> None:
    env = {**os.environ, "ZSG_API_KEY": ""}  # the test server has no key: the header is ignored
    last = ""
    for cmd in commands(block):
        cmd = rewrite(cmd, addr, scratch, zsg)
        if cmd.startswith("curl "):
            cmd = "curl -sS --fail-with-body " + cmd[5:]
        r = subprocess.run(cmd, shell=True, cwd=scratch, env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"{cmd}\n exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
        last = r.stdout
    if shown is not None:
        assert shape(json.loads(last)) == shape(json.loads(shown)), f"the answer's shape differs from the documented one:\n{last}"


def test_every_readme_shell_example_runs_as_written(server, zsg, tmp_path) -> None:
    ran = 0
    for doc in DOCS:
        for block, shown in blocks(doc.read_text()):
            if any(c.startswith("make ") for c in commands(block)):
                continue
            run_block(block, shown, server, tmp_path, zsg)
            ran += 1
    assert ran >= 3, f"only {ran} blocks ran"


def test_a_broken_example_fails_the_check(server, zsg, tmp_path) -> None:
    """The check can fail: an example naming a file nothing creates, or a wrong flag."""
    for broken in ["curl -F image=@/tmp/no-such-frame.png -F query=bowl localhost:8080/ground", "./target/release/zsg ground --image /tmp/x.png --qeury bowl"]:
        with pytest.raises(AssertionError):
            run_block(broken, None, server, tmp_path, zsg)
    with pytest.raises(AssertionError, match="shape"):
        run_block(
            "./target/release/zsg synth --out /tmp/s --scenes 1 --seed 7\ncurl -F image=@/tmp/s/rgb/000000.png -F query=bowl localhost:8080/ground",
            '{"query": "x", "only_in_the_docs": 1}',
            server,
            tmp_path,
            zsg,
        )


def test_the_ros_command_without_a_workspace_listens_where_the_readme_publishes() -> None:
    """The no-workspace command must remap `caption` to the topic the README's `rostopic pub`
    sends to (the launch file does; a bare node listens on its own `caption`)."""
    text = (ROOT / "README.md").read_text()
    bash = [b for lang, b in ((m.group(1), m.group(2)) for m in BLOCK.finditer(text)) if lang == "bash"]
    node = next(b for b in bash if "nodes/zsg_bridge" in b)
    published = re.findall(r"rostopic pub -1 (\S+) std_msgs/String", text)
    assert published, "the README no longer shows how to send a caption"
    for topic in published:
        assert f"caption:={topic}" in node, f"the no-workspace command does not remap caption to {topic}"
