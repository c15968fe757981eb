"""Where an experiment's units of work run: in this process, or as tasks on a Ray cluster.

A :class:`Unit` is one independent piece of the pipeline (render a dataset split, extract
a split's features, train a run, calibrate it, evaluate it): a module-level function,
its (picklable) arguments, the CPUs it needs and the keys of the units it must follow.
Units exchange no data in memory: each reads its inputs from and writes its outputs to
the experiment's folders (the shared cache), and is a no-op when its output is already
there. So a unit that is run twice (a retried task) computes nothing twice and gives
the same files.

* :class:`LocalExecutor` (the default) runs the units one after the other, in order.
* :class:`RayExecutor` submits every unit as a Ray task with ``num_cpus`` = the unit's
  CPUs and its predecessors as dependencies; Ray runs independent units side by side,
  and re-runs a task whose worker died (``max_retries``). Ray is imported only here,
  only when asked for (``pip install grasp-console[cluster]``).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from core.errors import UserError

log = logging.getLogger(__name__)

#: Times Ray re-runs a task whose worker process died (killed, out of memory, node lost).
RAY_MAX_RETRIES = 3


@dataclass(frozen=True)
class Unit:
    """One unit of work: ``fn(*args)``, after the units named in ``after``."""

    key: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    cpus: float = 1.0
    after: tuple[str, ...] = ()

    @property
    def kind(self) -> str:
        """The stage the unit belongs to: the part of the key before the first ``:``."""
        return self.key.split(":", 1)[0]


class Executor(Protocol):
    name: str

    def run(self, units: Sequence[Unit], *, progress: bool = False) -> dict[str, Any]: ...


def check_order(units: Sequence[Unit]) -> None:
    """Keys unique, and every unit after the units it depends on (ValueError otherwise)."""
    seen: set[str] = set()
    for u in units:
        if u.key in seen:
            raise ValueError(f"unit {u.key!r} is listed twice")
        missing = [k for k in u.after if k not in seen]
        if missing:
            raise ValueError(f"unit {u.key!r} depends on {missing}, which do not come before it")
        seen.add(u.key)


def _call(fn: Callable[..., Any], args: tuple[Any, ...], *_after: Any) -> Any:
    """Run one unit (the predecessors' results are only there to order the tasks)."""
    return fn(*args)


class LocalExecutor:
    """Runs the units in this process, one after the other (today's behaviour)."""

    name = "local"

    def run(self, units: Sequence[Unit], *, progress: bool = False) -> dict[str, Any]:
        from tqdm import tqdm

        check_order(units)
        out: dict[str, Any] = {}
        bar = tqdm(units, desc="units", unit="unit", disable=not progress)
        for u in bar:
            bar.set_postfix_str(u.key.split(":", 1)[-1][-40:])
            out[u.key] = _call(u.fn, u.args)
        return out


class RayExecutor:
    """Runs the units as Ray tasks on the cluster this process is connected to.

    ``address``: ``"auto"`` joins the cluster started on this machine with ``ray start``,
    ``"local"`` starts a private one-machine instance for this process (all its CPUs),
    anything else is a cluster address (``HOST:6379`` or ``ray://HOST:10001``). When Ray
    is already initialised in this process (tests, notebooks), that instance is used.
    """

    name = "ray"

    def __init__(self, address: str = "auto", *, max_retries: int = RAY_MAX_RETRIES) -> None:
        self.address = address
        self.max_retries = int(max_retries)
        self._ray = import_ray()
        if not self._ray.is_initialized():
            self._connect()

    def _connect(self) -> None:
        ray = self._ray
        try:
            if self.address == "local":
                ray.init(
                    include_dashboard=False,
                    _node_ip_address="127.0.0.1",
                    log_to_driver=False,
                )
            else:
                ray.init(address=self.address, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            hint = (
                "start one with `ray start --head` on this machine"
                if self.address == "auto"
                else "check the address and that `ray start` runs there"
            )
            if self.address != "local" and os.environ.get("RAY_AUTH_MODE") != "token":
                # Ray reports a refused token as a failed connection.
                hint += (
                    "; if the cluster uses token authentication, set RAY_AUTH_MODE=token "
                    "here too and give this machine the cluster's token (~/.ray/auth_token "
                    "or RAY_AUTH_TOKEN)"
                )
            raise UserError(f"cannot join the Ray cluster at {self.address!r}: {e}; {hint}") from e
        log.info("ray: connected (%s), %s", self.address, ray.cluster_resources())

    def run(self, units: Sequence[Unit], *, progress: bool = False) -> dict[str, Any]:
        from tqdm import tqdm

        ray = self._ray
        check_order(units)
        # A unit that asks for more CPUs than any machine has would wait forever.
        node_cpus = max(
            (float(n["Resources"].get("CPU", 0)) for n in ray.nodes() if n.get("Alive")),
            default=0.0,
        )
        if node_cpus <= 0:
            raise UserError("the Ray cluster has no machine with CPUs; start a worker on one")
        task = ray.remote(_call)
        refs: dict[str, Any] = {}
        for u in units:
            refs[u.key] = task.options(
                num_cpus=min(u.cpus, node_cpus),
                max_retries=self.max_retries,
                retry_exceptions=False,  # a unit's own error is not fixed by re-running it
                name=u.key[-100:],
            ).remote(u.fn, u.args, *(refs[k] for k in u.after))
        key_of = {ref: key for key, ref in refs.items()}
        pending = list(refs.values())
        out: dict[str, Any] = {}
        t0 = time.perf_counter()
        with tqdm(total=len(pending), desc="units (ray)", unit="unit", disable=not progress) as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    out[key_of[ref]] = self._get(ref, key_of[ref], pending)
                    bar.update()
        log.info("ray: %d units in %.1f s", len(units), time.perf_counter() - t0)
        return {u.key: out[u.key] for u in units}

    def _get(self, ref: Any, key: str, pending: list[Any]) -> Any:
        ray = self._ray
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as e:
            for p in pending:
                ray.cancel(p)
            cause = e.cause if isinstance(e.cause, BaseException) else None
            if isinstance(cause, UserError):
                raise UserError(f"{key}: {cause}") from cause
            raise RuntimeError(f"unit {key} failed on the cluster: {cause or e}") from e
        except ray.exceptions.RayError as e:  # worker died more often than max_retries
            for p in pending:
                ray.cancel(p)
            raise RuntimeError(
                f"unit {key} could not be run on the cluster ({type(e).__name__}: {e}); its "
                "finished units are kept, so re-running the same command resumes"
            ) from e


def import_ray() -> Any:
    """The ``ray`` module, or a UserError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise UserError(
            "--ray needs Ray, which is not installed; install the cluster extra: "
            "pip install 'grasp-console[cluster]'"
        ) from None
    return ray


def make_executor(ray: str | None) -> Executor:
    """The executor for ``--ray`` (None: run locally)."""
    if ray is None:
        return LocalExecutor()
    if not ray.strip():
        raise UserError("--ray needs 'auto', 'local' or a cluster address such as HOST:6379")
    return RayExecutor(ray.strip())
