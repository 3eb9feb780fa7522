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


# What each example of the README claims, on the scenes its first block renders: the phrase's
# first box lies on the named object (IoU >= 0.5 with its ground-truth box), with depth it has a
# cloud, and a phrase naming nothing there is not found.
CLAIMS = {
    ("000000", "the blue flashlight"): ("flashlight", "blue"),
    ("000001", "the box left of the book"): ("box", "white"),
    ("000002", "the blue bowl"): ("bowl", "blue"),
    ("000002", "bowl"): ("bowl", "blue"),
    ("000003", "the red plate"): ("plate", "red"),
}


def _iou(a: list[float], b: list[float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_every_readme_example_shows_what_it_says(server, zsg, tmp_path) -> None:
    env = {**os.environ, "ZSG_API_KEY": ""}
    checked = set()
    for block, _ in blocks((ROOT / "README.md").read_text()):
        for cmd in commands(block):
            if cmd.startswith("make "):
                break
            shell = rewrite(cmd, server, tmp_path, zsg)
            if shell.startswith("curl "):
                shell = "curl -sS --fail-with-body " + shell[5:]
            out = subprocess.run(shell, shell=True, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300).stdout
            scene = re.search(r"rgb/(\d{6})\.png", cmd)
            query = re.search(r'query[= ](?:"([^"]+)"|(\S+))', cmd)
            if not (scene and query and out.lstrip().startswith("{")):
                continue
            answer, key = json.loads(out), (scene.group(1), query.group(1) or query.group(2))
            # Several phrases: the first answer is the first phrase's.
            answer = answer.get("answers", [answer])[0]
            if key in CLAIMS:
                category, colour = CLAIMS[key]
                record = next(json.loads(line) for line in (tmp_path / "scenes" / "scenes.jsonl").read_text().splitlines() if json.loads(line)["scene"] == key[0])
                truth = next(o["bbox"] for o in record["objects"] if o["category"] == category and o["colour"] == colour)
                box = answer["boxes"][0]
                assert _iou([box["x1"], box["y1"], box["x2"], box["y2"]], truth) >= 0.5, f"{cmd}: the box is not on the {colour} {category}: {answer}"
                if "depth=@" in cmd:
                    assert box.get("cloud", {}).get("points", 0) > 100, f"{cmd}: no cloud to show: {answer}"
                checked.add(key)
    assert checked == set(CLAIMS), f"examples no longer in the README: {set(CLAIMS) - checked}"
    # The text's claim about a phrase naming nothing there.
    text = (ROOT / "README.md").read_text()
    assert '`query="the bowl"` (there is no bowl)' in text
    shown = subprocess.run(
        ["curl", "-sS", "-F", f"image=@{tmp_path}/scenes/rgb/000000.png", "-F", "query=the bowl", "-F", "min_score=0.99", f"http://{server}/ground"], capture_output=True, text=True
    ).stdout
    answer = json.loads(shown)
    assert answer["found"] is False and "best_confidence" in answer, answer
