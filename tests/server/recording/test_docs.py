"""docs/recording.md lists every channel the writer makes, with its schema."""

from __future__ import annotations

import re
from pathlib import Path

from server.recording.channels import CHANNELS

DOC = Path(__file__).resolve().parents[3] / "docs" / "recording.md"


def test_every_channel_is_documented_with_its_schema() -> None:
    rows = {
        m.group(1): m.group(2)
        for m in re.finditer(r"^\| `(/[a-z]+)` \| `([\w.]+)` ", DOC.read_text(), re.M)
    }
    assert rows == {c.topic: c.schema for c in CHANNELS}
