"""One tiny experiment for the whole test run.

Several tests need a finished ``grasp experiment --preset tiny --backbone random`` run
(seed 0): the end-to-end check reads its metrics, the resume check resumes a copy, the
seed and Ray tests compare their runs with it, and the shipped-backbone check and the
``grasp robustness`` check reuse its rendered frames. Rendering and training it once instead of
in every test saves minutes of the suite.

It is built once per test run, whatever the number of pytest-xdist workers: the first
worker to ask builds it under a file lock in the run's shared temporary folder; the others
wait for the lock and read the result. Tests must treat the folder as read-only (copy what
they change); :func:`copy_dataset` copies its frames without the feature caches.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from filelock import FileLock

#: The command the reference run is, as a user types it (seed 0 is the default).
TINY_ARGV = ["experiment", "--preset", "tiny", "--backbone", "random", "--no-progress"]


@dataclass(frozen=True)
class TinyExperiment:
    out: Path  # the experiment folder (read-only)
    metrics: dict[str, Any]  # its metrics.json

    @property
    def dataset(self) -> Path:
        return self.out / "dataset"


def _shared_root(factory: pytest.TempPathFactory, worker_id: str) -> Path:
    base = factory.getbasetemp()
    # Under xdist each worker has its own basetemp below one shared folder.
    return base if worker_id == "master" else base.parent


@pytest.fixture(scope="session")
def tiny_experiment(tmp_path_factory: pytest.TempPathFactory, worker_id: str) -> TinyExperiment:
    from grasp.cli import main

    root = _shared_root(tmp_path_factory, worker_id)
    out = root / "tiny-experiment"
    done = root / "tiny-experiment.done"
    with FileLock(str(root / "tiny-experiment.lock")):
        if not done.exists():
            if out.exists():  # a worker died while building it: start over
                shutil.rmtree(out)
            assert main([*TINY_ARGV, "--out", str(out)]) == 0
            done.write_text("ok")
    return TinyExperiment(out, json.loads((out / "metrics.json").read_text()))


def copy_dataset(src: Path, dst: Path) -> Path:
    """The rendered frames of ``src`` (a dataset folder) in ``dst``, without the feature
    caches, for a test that extracts features with another backbone."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("features", "*.lock"))
    return dst
