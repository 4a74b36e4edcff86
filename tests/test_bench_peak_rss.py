"""make bench's monitor memory: the peak resident memory of the child process itself, not the
high-water mark wait4 reports, which holds the forking process's memory from before the exec."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from bench.monitor import PeakRss, vm_hwm_kb

MB = 1 << 20


def test_vm_hwm_of_a_status_text():
    status = "Name:\tpython3\nState:\tS (sleeping)\nVmPeak:\t  812344 kB\nVmHWM:\t   81920 kB\nVmRSS:\t   80100 kB\n"
    assert vm_hwm_kb(status) == 81920
    assert vm_hwm_kb("Name:\tpython3\nState:\tZ (zombie)\nThreads:\t1\n") is None


@pytest.mark.skipif(not os.path.exists(f"/proc/{os.getpid()}/status"), reason="needs Linux /proc")
def test_the_peak_is_the_childs_own_not_its_parents():
    child_mb, parent_mb = 40, 160
    ballast = b"\x01" * (parent_mb * MB)      # the parent's high-water mark, above the child's
    code = f"import time; b = b'\\x01' * ({child_mb} << 20); time.sleep(0.4)"
    proc = subprocess.Popen([sys.executable, "-c", code])
    del ballast
    watch = PeakRss(proc.pid, interval_s=0.01)
    peak_mb = watch.stop(timeout_s=20)
    _, status, usage = os.wait4(proc.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    # the child's bytes plus an interpreter (about 10 MB), far below the parent's
    assert child_mb <= peak_mb < child_mb + 40, peak_mb
    # what wait4 says instead: the parent's memory from before the exec
    assert usage.ru_maxrss / 1024 >= parent_mb, usage.ru_maxrss


def test_a_process_gone_before_the_first_reading_has_no_peak():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    assert PeakRss(proc.pid).stop(timeout_s=5) is None
