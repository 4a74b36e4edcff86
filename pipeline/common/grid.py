"""The flight table's time grid: one sample rate for every flight table, window and stream.

The numpy-only runtime on the vehicle keeps its own copy (``hexfdi_runtime.SAMPLE_RATE_HZ``: the
vehicle packages import nothing of ``pipeline``); ``tests/test_params.py`` keeps the two equal.
"""

SAMPLE_RATE_HZ = 50.0   # Hz: the thesis's 50 Hz windows (REFERENCE.md section 1)
