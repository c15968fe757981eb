"""The model picker: ``GET /api/settings/runs`` lists the run folders under ``runs_dir``,
``PUT /api/settings/run`` switches the console's recognizer to one (a real run folder,
loaded with the real backbone) — audited and recorded on the recording's ``/settings``."""

from __future__ import annotations

import shutil
from pathlib import Path

import httpx

from server.app import ServerThread, create_app
from server.recording.reader import messages
from server.recording.setup import build_recording
from server.runtime.assembly import run_loader
from server.settings import ConsoleConfig
from tests.server.auth.helpers import bearer, login_token, make_auth
from tests.server.conftest import make_console

REPO = Path(__file__).resolve().parents[2]
BMLP = REPO / "models" / "checkpoints" / "bmlp"
NAMES = ("bottle", "box", "mug", "ball")  # the shipped runs' classes


def test_model_picker_lists_switches_audits_and_records(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    shutil.copytree(BMLP, runs / "bmlp-lab")
    (runs / "half-made").mkdir()  # no head, no calibrator: not offered
    (runs / "half-made" / "config.json").write_text("{}")
    cfg = ConsoleConfig(viser=False, runs_dir=runs, recordings_dir=tmp_path / "rec")
    console, _ = make_console(names=NAMES, runs_dir=runs, load_run=run_loader(cfg))
    auth = make_auth(tmp_path / "db")
    app = create_app(console, auth=auth)
    recording = build_recording(console, cfg, auth=auth)
    app.state.recording = recording
    server = ServerThread(app, host="127.0.0.1", port=0)
    op = httpx.Client(headers=bearer(login_token(auth, "op")), timeout=60)
    obs = httpx.Client(headers=bearer(login_token(auth, "obs")), timeout=60)
    try:
        console.start()
        server.start()
        path = recording.start("run.mcap")
        url = server.url

        got = op.get(f"{url}/api/settings/runs").json()
        assert got["runs_dir"] == str(runs) and got["active"] is None
        assert [r["name"] for r in got["runs"]] == ["bmlp-lab"]
        assert got["runs"][0]["kind"] == "bmlp" and got["runs"][0]["classes"] == list(NAMES)

        # observers may look, not switch; bad names and missing runs change nothing
        assert obs.get(f"{url}/api/settings/runs").status_code == 200
        assert obs.put(f"{url}/api/settings/run", json={"run": "bmlp-lab"}).status_code == 403
        for bad, status in (("../bmlp-lab", 409), ("half-made", 409), ("none", 409)):
            r = op.put(f"{url}/api/settings/run", json={"run": bad})
            assert r.status_code == status, (bad, r.text)
        assert op.put(f"{url}/api/settings/run", json={"run": 3}).status_code == 422
        assert console.run is None

        r = op.put(f"{url}/api/settings/run", json={"run": "bmlp-lab"})
        assert r.status_code == 200 and r.json()["model"] == "bmlp"
        assert console.run == "bmlp-lab"
        assert console.recognizer is not None and console.recognizer.model_name == "bmlp"
        assert op.get(f"{url}/api/settings/runs").json()["active"] == "bmlp-lab"

        # back to the shipped model: the console's own loader (here the test's fake)
        r = op.put(f"{url}/api/settings/run", json={"run": None})
        assert r.status_code == 409  # the fake console has no shipped bmlp to go back to
        assert console.run == "bmlp-lab"  # nothing changed
        console.loop.wait_started(10)
    finally:
        recording.stop()
        op.close()
        obs.close()
        server.stop()
        console.stop()

    entries = [e for e in auth.audit.entries(action="model.switch")]
    assert len(entries) == 1
    assert entries[0].username == "op"
    assert entries[0].detail == {
        "run": {"from": None, "to": "bmlp-lab"},
        "model": {"from": "bmlp", "to": "bmlp"},
    }
    auth.close()
    runs_recorded = [m.decoded.get("run") for m in messages(path, topics={"/settings"})]
    assert runs_recorded[0] is None and runs_recorded[-1] == "bmlp-lab"
