"""Experiment units as Ray tasks: the same metrics as the local run, and a worker killed
in the middle of a unit is retried to the same result.

One Ray instance for the module (``ray.init(num_cpus=2)``, 127.0.0.1, no dashboard): its
start-up takes seconds. Skipped when Ray (the ``cluster`` extra) is not installed.
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ray = pytest.importorskip(
    "ray", reason="Ray is not installed (pip install 'grasp-console[cluster]')"
)

from models.experiment.executor import RayExecutor, Unit  # noqa: E402
from models.experiment.pipeline import (  # noqa: E402
    EXPERIMENT_PRESETS,
    finish_experiment,
    plan_experiment,
)

from .conftest import TinyExperiment  # noqa: E402

pytestmark = pytest.mark.slow
TINY = EXPERIMENT_PRESETS["tiny"]


@pytest.fixture(scope="module")
def ray_instance() -> Iterator[None]:
    # ray.init installs its own SIGTERM/SIGINT handlers in this process; give the later
    # tests (which check the console's own signal handling) the handlers back.
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        log_to_driver=False,
        configure_logging=False,
    )
    try:
        yield
    finally:
        ray.shutdown()
        for s, h in handlers.items():
            signal.signal(s, h)


@pytest.fixture(scope="module")
def local_run(tiny_experiment: TinyExperiment) -> tuple[Path, dict[str, Any]]:
    """The tiny preset (random backbone, seed 0) run without Ray: the reference (the
    shared tiny experiment of conftest.py)."""
    return tiny_experiment.out, _numbers(tiny_experiment.out / "metrics.json")


def _numbers(path: Path) -> dict[str, Any]:
    """metrics.json without what differs between equal runs (timings, command, paths)."""
    doc: dict[str, Any] = json.loads(path.read_text())
    doc.pop("run")
    doc.pop("figures")
    return doc


def _same_results(a: Path, b: Path, model: str) -> int:
    """Every per-frame result file of ``model``'s runs under experiment folder ``a`` equals
    the one under ``b``, array by array; returns how many were compared."""
    files = sorted((a / "results").rglob(f"{model}/*.npz"))
    for f in files:
        got, want = np.load(f), np.load(b / f.relative_to(a))
        assert sorted(got.files) == sorted(want.files), f
        for k in got.files:
            np.testing.assert_array_equal(got[k], want[k], err_msg=f"{f.relative_to(a)}: {k}")
    return len(files)


def test_a_one_model_sweep_on_ray_gives_the_local_runs_results(
    ray_instance: None, local_run: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    """``make test``'s size of the sweep below: every kind of unit (dataset splits,
    features, training, calibration, evaluation) runs as a Ray task, for one model, and
    gives the local run's per-frame results bit for bit."""
    from models.experiment.sweep import parse_sweep, run_sweep

    sweep = parse_sweep(
        {"preset": "tiny", "seeds": [0], "backbones": ["random"], "models": ["BMLP"]}
    )
    out = tmp_path / "sweep"
    doc = run_sweep(sweep, out, executor=RayExecutor(), progress=False)
    assert [(c["backbone"], c["calibrator"]) for c in doc["cells"]] == [("random", "calnet")]
    ref_out, reference = local_run
    assert _same_results(out / "random" / "seed-0", ref_out, "BMLP") >= 5
    cell = _numbers(out / "random" / "calnet" / "seed-0" / "metrics.json")
    assert {ds: acc["BMLP"] for ds, acc in cell["accuracy"].items()} == {
        ds: acc["BMLP"] for ds, acc in reference["accuracy"].items()
    }


@pytest.mark.long
def test_a_tiny_sweep_on_ray_gives_the_metrics_of_the_local_run(
    ray_instance: None, local_run: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    from models.experiment.sweep import parse_sweep, run_sweep

    sweep = parse_sweep(
        {
            "preset": "tiny",
            "seeds": [0],
            "backbones": ["random"],
            "calibrators": ["calnet", "temperature"],
        }
    )
    out = tmp_path / "sweep"
    doc = run_sweep(sweep, out, executor=RayExecutor(), progress=False)
    assert [(c["backbone"], c["calibrator"]) for c in doc["cells"]] == [
        ("random", "calnet"),
        ("random", "temperature"),
    ]
    _, reference = local_run
    assert _numbers(out / "random" / "calnet" / "seed-0" / "metrics.json") == reference
    # The temperature cell reports the same runs with another headline confidence.
    temp = _numbers(out / "random" / "temperature" / "seed-0" / "metrics.json")
    assert temp["accuracy"] == reference["accuracy"]
    assert (
        temp["calibration"]["Clean"]["BMLP"]["ece"]
        == reference["posthoc"]["temperature"]["Clean"]["BMLP"]["ece"]
    )
    summary = json.loads((out / "random" / "calnet" / "metrics.json").read_text())
    assert summary["kind"] == "seed-summary" and summary["seeds"] == [0]
    assert summary["mean"]["accuracy"] == reference["accuracy"]


def die_once_mid_unit(marker: str, fn: Callable[..., Any], *args: Any) -> Any:
    """Run ``fn(*args)``; on the first attempt (no ``marker`` yet) the worker process
    dies right after the unit's first result file is written."""
    import models.experiment.units as units

    if not os.path.exists(marker):
        save = units.save_results

        def save_then_die(path: Path, fr: Any) -> None:
            save(path, fr)
            Path(marker).write_text(f"{os.getpid()} {path.name}")
            os._exit(1)

        units.save_results = save_then_die
    return fn(*args)


@pytest.mark.parametrize(
    "models",
    [pytest.param(("BGRU",), id="BGRU"), pytest.param(None, id="all", marks=pytest.mark.long)],
)
def test_a_task_killed_mid_run_is_retried_to_the_same_result(
    ray_instance: None,
    local_run: tuple[Path, dict[str, Any]],
    tmp_path: Path,
    models: tuple[str, ...] | None,
) -> None:
    """``make test`` runs it for one model's units and compares their per-frame results;
    ``make test-long`` for every model, comparing the whole metrics.json."""
    ref_out, reference = local_run
    out = tmp_path / "exp"
    # The reference's dataset (its features are cached: same random weights), so only
    # the training, calibration and evaluation units run here.
    chosen = {} if models is None else {"models": models}
    plan = plan_experiment(
        TINY, out, seed=0, backbone="random", dataset=ref_out / "dataset", progress=False, **chosen
    )
    marker = tmp_path / "killed"
    victim = "evaluate:" + str(out.resolve() / "runs" / "sytj" / "BGRU")
    assert victim in [u.key for u in plan.units]
    plan.units = [
        Unit(u.key, die_once_mid_unit, (str(marker), u.fn, *u.args), u.cpus, u.after)
        if u.key == victim
        else u
        for u in plan.units
    ]
    ran = RayExecutor().run(plan.units)
    pid, first = marker.read_text().split()
    assert int(pid) != os.getpid() and first == "Clean.npz"  # it died after one of four
    assert set(ran) == {u.key for u in plan.units}
    assert _same_results(out, ref_out, "BGRU") >= 5
    if models is None:
        finish_experiment(plan, ran)
        assert _numbers(out / "metrics.json") == reference


def test_a_failing_unit_reports_its_error(ray_instance: None, tmp_path: Path) -> None:
    from core.errors import UserError

    def _never() -> None:  # pragma: no cover - never called
        raise AssertionError

    units = [
        Unit("dataset:x", _raise_user_error, (str(tmp_path),)),
        Unit("features:x", _never, after=("dataset:x",)),
    ]
    with pytest.raises(UserError, match="dataset:x: no space left in"):
        RayExecutor().run(units)


def _raise_user_error(where: str) -> None:
    from core.errors import UserError

    raise UserError(f"no space left in {where}")


@pytest.mark.parametrize(
    ("auth_mode", "hinted"), [(None, True), ("token", False)], ids=["no-token", "token"]
)
def test_a_cluster_that_cannot_be_joined_is_a_clear_error(
    monkeypatch: pytest.MonkeyPatch, auth_mode: str | None, hinted: bool
) -> None:
    """Ray reports a refused token as a failed connection; the error says what to try."""
    import models.experiment.executor as executor
    from core.errors import UserError

    class FakeRay:
        @staticmethod
        def is_initialized() -> bool:
            return False

        @staticmethod
        def init(**kwargs: Any) -> None:
            raise ConnectionError("Failed to connect to Ray cluster at 10.0.0.9:6379")

    monkeypatch.setattr(executor, "import_ray", lambda: FakeRay)
    if auth_mode is None:
        monkeypatch.delenv("RAY_AUTH_MODE", raising=False)
    else:
        monkeypatch.setenv("RAY_AUTH_MODE", auth_mode)
    with pytest.raises(UserError, match=r"cannot join the Ray cluster at '10\.0\.0\.9:6379'") as e:
        RayExecutor("10.0.0.9:6379")
    assert "`ray start` runs there" in str(e.value)
    assert ("RAY_AUTH_MODE=token" in str(e.value)) is hinted
