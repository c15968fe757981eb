import os
import subprocess
import sys
import time

import pytest

from server.bench.proc_cpu import CpuMeter, chromium_kind, descendants

SPIN = "import time\nend = time.monotonic() + 30\nwhile time.monotonic() < end:\n    pass\n"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_meter_charges_each_group_with_its_own_processes() -> None:
    """A spinning child is charged CPU and a sleeping one none; both are found as
    descendants of this process."""
    spin = subprocess.Popen([sys.executable, "-c", SPIN])
    idle = subprocess.Popen(["sleep", "30"])
    try:
        assert {spin.pid, idle.pid} <= set(descendants(os.getpid()))
        meter = CpuMeter({"spin": lambda: [spin.pid], "idle": lambda: [idle.pid]})
        meter.start()
        time.sleep(0.5)
        used = meter.stop()
    finally:
        spin.kill()
        idle.kill()
        spin.wait()
        idle.wait()
    assert used["idle"] == 0.0
    assert used["spin"] > 0.0
    with pytest.raises(RuntimeError):
        meter.stop()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_chromium_process_is_known_by_its_type_argument() -> None:
    child = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(30)", "--type=gpu-process"]
    )
    try:
        deadline = time.monotonic() + 10
        while chromium_kind(child.pid) != "gpu-process" and time.monotonic() < deadline:
            time.sleep(0.01)  # until the child has exec'd
        assert chromium_kind(child.pid) == "gpu-process"
    finally:
        child.kill()
        child.wait()
    assert chromium_kind(os.getpid()) == "browser"  # no --type: the main process
    assert chromium_kind(child.pid) == "gone"
