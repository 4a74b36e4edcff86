"""hexfdi's motor-fault detector as it runs on the vehicle: numpy and the standard library only.

``detector.npz`` (written by the pipeline's export stage) holds the frozen LSTM, the random forest
as flat arrays, the normaliser, the window length, the flight context and the alarm rule;
:class:`Detector` loads it and classifies windows of P + 1 consecutive 50 Hz steps of the six
signals (rad/s) in batches or one sample at a time, with the latched alarm rule. The package is
its own distribution (``hexfdi-runtime``, built by ``make wheel``), so a companion computer
needs this package and numpy, nothing else.

One module per job:

==================  ==========================================================================
detector_file       the file format and version, reading it, every check and its error message
lstm                the LSTM kernels: batch (windows as columns) and streaming (chains in a ring)
forest              the forest: tree walks for batches, generated source for one window, settling
context             the flight context: causal averages over the flight, batch and streaming
alarm               the alarm rule: streaming latch, vectorised runs, settings, verdicts
scan                a recorded flight scanned at batch speed (forked workers), sliding windows
profiling           latency profiling on synthetic samples
parameters          the detector's parameter count: LSTM weights + forest node and leaf values
detector            :class:`Detector`, composing the above
cli                 the ``hexfdi-runtime`` command: ``profile``, ``score`` of CSV flights
==================  ==========================================================================

No module imports torch, sklearn, pandas, pyarrow or anything of ``pipeline``, and none may.
"""

__version__ = "0.1.0"   # the hexfdi-runtime distribution's version: tools/runtime-wheel/pyproject.toml reads it

from .alarm import ALARM_RULES, DEFAULT_ALARM, Verdict, alarm_runs
from .context import SAMPLE_RATE_HZ, context_features, context_names, ema_coefficient
from .detector import Detector
from .detector_file import FORMAT, FORMAT_VERSION, INPUT_TRANSFORMS, DetectorFileError
from .profiling import profile_latency
from .scan import Scan, sliding_windows

__all__ = ["ALARM_RULES", "DEFAULT_ALARM", "Detector", "DetectorFileError", "FORMAT", "FORMAT_VERSION",
           "INPUT_TRANSFORMS", "SAMPLE_RATE_HZ", "Scan", "Verdict", "__version__", "alarm_runs", "context_features",
           "context_names", "ema_coefficient", "profile_latency", "sliding_windows"]
