"""What the simulator's loop asks of a fault-tolerant response, and nothing more.

A response decides who tells a flight's controller that a motor has failed, when, and what the
controller then does (a new allocation, landing setpoints). The simulator knows none of that: it
hands a :class:`ResponseFactory` each batch's :class:`BatchStart` and calls the
:class:`LoopResponse` it gets back at fixed points of every rate-loop step. The closed loop
implements both (``pipeline.closedloop.response``). Arrays are the batch's, of its first ``n``
flights still flying; units: s, m (NED), m/s, rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, Sequence

import numpy as np


@dataclass(frozen=True)
class BatchStart:
    """A batch at its first step: its flights (sorted longest first) with the response of each
    (opaque to the simulator), the airframe and the batch's controller, each flight's slow changes
    (``drifts``, None for none), the log's length (rows) and rate (Hz) and the mission's
    ``log_start_fraction``; ``keep_samples`` asks the response to keep what it was fed."""

    specs: Sequence[Any]
    responses: Sequence[Any]
    airframe: Any
    controller: Any
    drifts: Sequence[Any]
    n_log: int
    log_hz: float
    log_start_fraction: float
    keep_samples: bool = False


class LoopResponse(Protocol):
    """The hooks the loop calls, in this order within a rate-loop step at time ``t`` (s)."""

    def tell_due(self, t: float, n: int, body) -> None:
        """Tell the flights whose time has come (``body``: the batch's dynamics state)."""

    def setpoints(self, t: float, n: int, pos_sp, vel_ff, yaw_sp, yawrate_ff) -> tuple:
        """The position (m), velocity (m/s), yaw (rad) and yaw-rate (rad/s) setpoints to fly, given
        the mission's: the told flights' replaced, the others as they are."""

    def told_mask(self, n: int) -> np.ndarray | None:
        """(n,) bool, the flights whose controller has been told; None when none has."""

    def mix_t(self, n: int):
        """The allocation matrices of the first n flights (``pipeline.sim.control.BatchMix``), None
        while no flight has been told (the nominal allocation)."""

    def stream(self, i: int, t: float, n: int, L: dict, hover_u: float, impact_t: np.ndarray, end_s: np.ndarray,
               body) -> None:
        """Log row ``i`` has just been written into ``L`` (the loop's log arrays, (n_log, B, ...))."""

    def record_impacts(self, new_impact: np.ndarray, vz: np.ndarray, n: int) -> None:
        """``new_impact`` (n,) flights touched the ground in this sub-step at vertical speed ``vz`` (m/s)."""

    def result(self, b: int) -> dict:
        """Flight b's record, kept as its :attr:`FlightResult.response`."""


class ResponseFactory(Protocol):
    """Begins a batch's response (picklable: batches may run in worker processes)."""

    def begin(self, start: BatchStart) -> LoopResponse:
        ...
