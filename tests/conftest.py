import os

# Offscreen MuJoCo rendering on the CPU; must be set before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def pytest_collection_modifyitems(config, items):  # type: ignore[no-untyped-def]
    """Tests marked ``slow`` first (stable otherwise). Under ``pytest -n auto --dist
    loadfile`` the workers take files in this order, so the few minute-long files start at
    once instead of leaving one worker running them alone at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
