import re
import subprocess
import sys
from pathlib import Path
from typing import Literal

import pytest
from pydantic import BaseModel, Field

from server.wire import tsgen

ROOT = Path(__file__).resolve().parents[3]


def test_committed_typescript_matches_the_schema() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "server.wire.tsgen", "--check"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr


def test_check_fails_on_drift(tmp_path: Path) -> None:
    out = tmp_path / "protocol.ts"
    assert tsgen.main(["--out", str(out)]) == 0
    assert tsgen.main(["--out", str(out), "--check"]) == 0
    out.write_text(out.read_text() + "// edited\n")
    assert tsgen.main(["--out", str(out), "--check"]) == 1


class Inner(BaseModel):
    x: float


class Outer(BaseModel):
    """Doc line."""

    kind: Literal["outer"]
    names: list[str]
    inner: Inner | None
    table: dict[str, int]
    level: float = Field(default=0.5, ge=0, le=1)


def test_translation_of_schema_constructs() -> None:
    text = tsgen.generate([Inner, Outer], {"Any": (Inner, Outer)}, {"Kind": Literal["a", "b"]})
    assert 'export type Kind = "a" | "b";' in text
    assert "export interface Outer {" in text
    assert '  kind: "outer";' in text
    assert "  names: string[];" in text
    assert "  inner: Inner | null;" in text
    assert "  table: Record<string, number>;" in text
    assert "  level?: number;" in text
    assert "/** Doc line. */" in text
    assert "export type Any = Inner | Outer;" in text


def test_unexported_nested_model_is_an_error() -> None:
    with pytest.raises(tsgen.SchemaError):
        tsgen.generate([Outer], {}, {})


def _declared_types(text: str) -> set[str]:
    return set(re.findall(r"^\s*(?:export\s+)?(?:interface|type)\s+([A-Za-z_]\w*)", text, re.M))


def test_the_browser_declares_no_copy_of_a_generated_type() -> None:
    generated = _declared_types((ROOT / "web/src/generated/protocol.ts").read_text())
    assert {"Me", "Lease", "SessionDetail", "Participant", "Event", "Role"} <= generated
    copies = {
        str(p.relative_to(ROOT)): sorted(_declared_types(p.read_text()) & generated)
        for p in (ROOT / "web" / "src").rglob("*.ts")
        if "generated" not in p.parts
    }
    assert {k: v for k, v in copies.items() if v} == {}


def test_generated_api_types_follow_the_server() -> None:
    text = tsgen.generate()
    event = text[text.index("export interface Event {") :]
    assert "  wall: string;" in event[: event.index("}")]
    me = text[text.index("export interface Me {") :]
    assert '  role: "admin" | "clinician" | "operator" | "observer";' in me[: me.index("}")]
    assert "export type ControlReply = ControlAck | ErrorMessage;" in text


def test_two_models_of_one_name_are_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    class Me(BaseModel):  # another model named like the auth API's Me
        x: int

    import server.wire.protocol

    monkeypatch.setattr(
        server.wire.protocol, "WIRE_MODELS", (*server.wire.protocol.WIRE_MODELS, Me)
    )
    with pytest.raises(tsgen.SchemaError, match="two models named Me"):
        tsgen.browser_types()


def test_the_browser_gets_the_model_names_and_setting_ranges_of_the_vocabulary() -> None:
    from server.wire import vocabulary

    consts = tsgen.browser_constants()
    assert consts["MODEL_NAMES"] == list(vocabulary.MODEL_NAMES)
    assert consts["LIMITS"]["suspend_s"]["max"] == vocabulary.SUSPEND_S.hi
    assert consts["LIMITS"]["threshold"] == {"min": 0.0, "max": 1.0, "what": "θ", "unit": ""}
    assert 'export const MODEL_NAMES = ["bmlp", "bgru"] as const;' in tsgen.generate()
