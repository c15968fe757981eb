import os

# Offscreen MuJoCo rendering on the CPU; must be set before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


# Under pytest-xdist every worker gets its share of the cores for its thread pools
# (PyTorch and MKL through OpenMP, ONNX Runtime through GRASP_BACKBONE_THREADS, Mesa's
# llvmpipe renderer), set before any of them is imported; xdist names the worker count in
# the worker's environment before it reads this file. Without it each of two workers on
# two cores ran two threads per pool: a pool whose threads wait for each other on every
# layer while the other worker holds a core made the experiment-scale tests 2–3× slower in
# the full run than alone. A run without xdist keeps the defaults; an explicit setting in
# the environment wins (the xdist controller sets none, so its workers inherit none).
if "PYTEST_XDIST_WORKER" in os.environ:
    _share = len(os.sched_getaffinity(0)) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS", "GRASP_BACKBONE_THREADS"):
        os.environ.setdefault(_var, str(max(1, _share)))


def pytest_configure(config):  # type: ignore[no-untyped-def]
    """Keep the file order of :func:`pytest_collection_modifyitems` under xdist.

    pytest-xdist 3.6+ hands out ``--dist loadfile``'s files largest first by number of
    tests (``--loadscope-reorder``, on by default), which undid that order: the
    minute-long files, with one to five tests each, were handed out among the last.
    Turned off here unless the command line asks for it."""
    asked = "--loadscope-reorder" in config.invocation_params.args
    if hasattr(config.option, "loadscopereorder") and not asked:
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):  # type: ignore[no-untyped-def]
    """Tests marked ``slow`` first (stable otherwise). Under ``pytest -n auto --dist
    loadfile`` the workers take files in this order, so the few minute-long files start at
    once instead of leaving one worker running them alone at the end.

    The shared tiny experiment (tests/models/experiment/conftest.py) is built by the first
    test that asks for it while the others wait: the first file that uses it goes first,
    then the slow files that do not (the other worker's work meanwhile), then the other
    slow files that use it.

    The browser files (marked ``e2e``, 5-45 s each) come next and the many short unit-test
    files last, so the run ends on files of a second or two on both workers, not on the
    45-second browser file that happened to be handed out last."""

    def uses(item):  # type: ignore[no-untyped-def]
        return "tiny_experiment" in getattr(item, "fixturenames", ())

    slow_files = {i.path for i in items if i.get_closest_marker("slow") is not None}
    browser_files = {i.path for i in items if i.get_closest_marker("e2e") is not None}
    user_files = {i.path for i in items if uses(i)}
    builder = next((i.path for i in items if uses(i)), None)

    def rank(item):  # type: ignore[no-untyped-def]
        # Whole files move together: a worker runs a file's tests in one go.
        if item.path == builder:
            return 0
        if item.path in slow_files:
            return 2 if item.path in user_files else 1
        return 3 if item.path in browser_files else 4

    items.sort(key=rank)
