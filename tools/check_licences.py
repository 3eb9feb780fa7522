"""Checks the licence of every Rust crate in Cargo.lock and every npm package in package-lock.json
against the permissive licences this MIT project can ship with (the role `cargo deny check
licenses` plays, without installing it). A package whose licence expression cannot be satisfied
by the allowed licences fails the check, named with its version.

    python tools/check_licences.py        (make lint runs it)
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {
    "MIT",
    "Apache-2.0",
    "Apache-2.0 WITH LLVM-exception",
    "BSD-2-Clause",
    "BSD-3-Clause",
    "ISC",
    "Zlib",
    "Unicode-3.0",
    "Unicode-DFS-2016",
    "BSL-1.0",
    "0BSD",
    "Unlicense",
    "CC0-1.0",
    "MPL-2.0",
}


def satisfiable(expression: str) -> bool:
    """Whether an SPDX-like expression ("A OR B", "(A OR B) AND C", old "A/B") allows shipping
    under the allowed licences: every AND term needs one allowed alternative."""
    expr = expression.replace("/", " OR ")
    expr = re.sub(r"\s+", " ", expr).strip()
    for term in re.split(r"\bAND\b", expr):
        alternatives = [a.strip(" ()") for a in re.split(r"\bOR\b", term)]
        if not any(a in ALLOWED for a in alternatives):
            return False
    return True


def crates() -> list[tuple[str, str]]:
    meta = json.loads(subprocess.run(["cargo", "metadata", "--format-version", "1", "--locked"], cwd=ROOT, check=True, capture_output=True, text=True).stdout)
    return [(f"{p['name']} {p['version']}", p.get("license") or "") for p in meta["packages"] if p["name"] != "zsg-serve"]


def npm_packages() -> list[tuple[str, str]]:
    lock = json.loads((ROOT / "package-lock.json").read_text())
    return [(f"{path.removeprefix('node_modules/')} {p.get('version', '')}", p.get("license", "")) for path, p in lock.get("packages", {}).items() if path]


def main() -> int:
    bad = [(name, lic) for name, lic in crates() + npm_packages() if not satisfiable(lic)]
    for name, lic in bad:
        print(f"{name}: licence {lic or '(none declared)'} is not among the allowed ones (tools/check_licences.py ALLOWED)")
    if not bad:
        print("licences: every crate and npm package is under an allowed licence")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
