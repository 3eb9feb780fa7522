"""The licence check reads SPDX expressions the way they combine: an OR needs one allowed
alternative, every AND term needs one; an undeclared licence fails."""

from __future__ import annotations

import sys

from conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from check_licences import satisfiable  # noqa: E402


def test_licence_expressions_are_read_as_spdx_combines_them() -> None:
    assert satisfiable("MIT OR Apache-2.0") and satisfiable("MIT/Apache-2.0") and satisfiable("Apache-2.0 WITH LLVM-exception OR MIT")
    assert satisfiable("(MIT OR Apache-2.0) AND Unicode-3.0")
    assert satisfiable("MIT OR GPL-3.0-only")
    assert not satisfiable("GPL-3.0-only")
    assert not satisfiable("(MIT OR Apache-2.0) AND GPL-3.0-only")
    assert not satisfiable("")
