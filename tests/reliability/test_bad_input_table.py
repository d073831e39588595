"""docs/reliability.md's table of bad inputs and failures names, per row, the test that
covers it; every named test exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_every_row_of_the_bad_input_table_names_an_existing_test():
    text = (ROOT / "docs" / "reliability.md").read_text()
    section = text.split("## Bad input and failures", 1)[1]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "---" not in line]
    rows = rows[1:]  # the header
    assert len(rows) >= 30
    for row in rows:
        found = re.findall(r"`(tests/[\w/]+\.py)::(\w+)`", row)
        assert found, f"row names no test: {row}"
        for path, name in found:
            source = (ROOT / path).read_text()
            assert re.search(rf"^def {name}\(", source, flags=re.M), f"{path}::{name} missing"
