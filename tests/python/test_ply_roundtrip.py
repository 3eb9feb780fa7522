"""Every PLY the server writes reads back with an independent reader (plyfile): same point count
as the JSON says, MeshLab/Open3D property names, coordinates that are exactly the depth frame
back-projected with the intrinsics, and colours that are the RGB frame's pixels."""

from __future__ import annotations

import io
import json
import subprocess

import cv2
import numpy as np
import plyfile
import pytest
from conftest import ROOT, run

FIXTURE = ROOT / "target" / "fixture-bundle"


@pytest.fixture(scope="module")
def server(zsg):
    p = subprocess.Popen([str(zsg), "serve", "--port", "0", "--model", str(FIXTURE)], stdout=subprocess.PIPE, text=True)
    addr = p.stdout.readline().split("http://")[1].split()[0]
    while p.stdout.readline().strip() != "ready":
        pass
    yield f"http://{addr}"
    p.terminate()
    p.wait(timeout=10)


def curl(url: str, *fields: str) -> bytes:
    args = ["curl", "-sS", "--fail-with-body"]
    for f in fields:
        args += ["-F", f]
    return subprocess.run(args + [url], check=True, capture_output=True).stdout


@pytest.mark.parametrize("fmt", ["ply", "ply_ascii"])
def test_server_ply_reads_back_with_plyfile(server, zsg, tmp_path, fmt) -> None:
    ds = tmp_path / "ds"
    run(zsg, "synth", "--out", ds, "--scenes", "3", "--seed", "5")
    rgb_path, depth_path = ds / "rgb" / "000001.png", ds / "depth" / "000001.png"
    fields = [f"image=@{rgb_path}", f"depth=@{depth_path}", "query=the bowl", "top_k=3"]
    meta = json.loads(curl(f"{server}/ground", *fields))
    for i, box in enumerate(meta["boxes"]):
        if "cloud" not in box:
            continue
        data = curl(f"{server}/ground?format={fmt}&box={i}", *fields)
        ply = plyfile.PlyData.read(io.BytesIO(data))
        v = ply["vertex"]
        assert [p.name for p in v.properties] == ["x", "y", "z", "red", "green", "blue"]
        assert ply.text == (fmt == "ply_ascii") and (ply.byte_order == "<" or ply.text)
        assert len(v) == box["cloud"]["points"] > 0
        xyz = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64)
        assert np.allclose(xyz.mean(0), box["cloud"]["centroid"], atol=1e-4)
        assert np.allclose(xyz.min(0), box["cloud"]["min"], atol=1e-4) and np.allclose(xyz.max(0), box["cloud"]["max"], atol=1e-4)
        # Project back with the default intrinsics: every point lands on its pixel, at its depth.
        fx, fy, cx, cy = 570.3, 570.3, 320.0, 240.0
        u = np.rint(xyz[:, 0] * fx / xyz[:, 2] + cx).astype(int)
        w = np.rint(xyz[:, 1] * fy / xyz[:, 2] + cy).astype(int)
        depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000.0
        assert np.allclose(depth[w, u], xyz[:, 2], atol=1e-5)
        rgb = cv2.cvtColor(cv2.imread(str(rgb_path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        colours = np.stack([v["red"], v["green"], v["blue"]], 1)
        assert (colours == rgb[w, u]).all(), "colours are not the RGB frame's pixels"
        return
    pytest.fail(f"no box with a cloud: {meta}")
