"""The evidence behind ``simulate.flyability.min_decay_per_s``: the check's decay rate of many
domain draws against how the same draws fly a long healthy hover.

``python -m pipeline.sim.flyability_study [--draws 1024] [--hover-s 15] [--airframe NAME]`` draws
vehicles from params.yaml's ``simulate`` block (seed ``--seed``), measures each one's decay rate
(:func:`pipeline.sim.flyability.ring_decay_per_s`) and flies it ``--hover-s`` seconds in hover
with the dataset's wind, gusts and gyro noise (no logged-rate noise or topic hold: they do not
touch the flight, only its log), then prints, for a few thresholds, the share of draws that pass
and the steady-hover rate RMS (:func:`steady_rate_rms`) of those that pass.
"""

from __future__ import annotations

import argparse
import copy
import sys
from typing import Sequence

import numpy as np

from pipeline.sim.simulator import FlightResult

OSCILLATING_RAD_S = 0.3   # a hover above this steady rate RMS is not a tuned vehicle's


def steady_rate_rms(result: FlightResult) -> float:
    """RMS (rad/s) of the logged body rates' 3-axis norm in steady flight: from the mission start
    (climb done, ``mission.hover_settle_s`` settled) to the fault onset, or to the end of a healthy
    flight's would-be onset. NaN when the window holds no sample."""
    t = result.t_s
    inside = (t >= result.spec.mission_start_s) & (t < result.spec.onset_s)
    if not inside.any():
        return float("nan")
    x = result.rates_rad_s[inside].astype(np.float64)
    return float(np.sqrt(np.mean(np.sum(x ** 2, axis=1))))


def study(simulate: dict, airframes: dict | None, draws: int, seed: int, hover_s: float,
          airframe: str | None = None, thresholds: Sequence[float] = (0.0, 1.0, 2.0, 3.0, 4.0)) -> str:
    """The study's table as text (see the module docstring)."""
    from pipeline.sim.airframes import airframe_from_params
    from pipeline.sim.config import sim_config_from_params
    from pipeline.sim.flyability import ring_decay_per_s
    from pipeline.sim.scenario import draw_spec
    from pipeline.sim.simulator import simulate_flights

    sim = copy.deepcopy(dict(simulate))
    sim.setdefault("domain", {})
    sim["domain"].update(log_noise_rad_s=[0.0, 0.0], topic_rate_hz=[0.0, 0.0])
    sim.setdefault("mission", {})
    sim["mission"].update(onset_s=[hover_s, hover_s], post_fault_s=0.1)
    cfg = sim_config_from_params(sim)
    af = airframe_from_params(airframe or sim.get("airframe", "typhoon_h480"), airframes)
    specs = [draw_spec(seed, i, 0, af.n_motors, cfg, mission="hover") for i in range(draws)]
    decay = ring_decay_per_s(specs, af, cfg)
    rms = np.array([steady_rate_rms(r) for r in simulate_flights(specs, af, cfg, progress=None)])
    bad = rms > OSCILLATING_RAD_S
    lines = [f"{af.name}: {draws} draws (seed {seed}) flown {hover_s:g} s in hover; {int(bad.sum())} above "
             f"{OSCILLATING_RAD_S} rad/s steady rate RMS ({int((rms > 1.0).sum())} above 1 rad/s)",
             f"decay rate (1/s) of those: max {decay[bad].max():.2f}" if bad.any() else "decay rate: none oscillates",
             f"of the others: min {decay[~bad].min():.2f}, median {np.median(decay[~bad]):.2f}",
             "min_decay_per_s  pass  oscillating passed  max rate RMS passed (rad/s)"]
    for thr in thresholds:
        ok = decay >= thr
        lines.append(f"{thr:15.1f}  {ok.mean():4.2f}  {int((ok & bad).sum()):18d}  "
                     f"{rms[ok].max() if ok.any() else float('nan'):.3f}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    from pipeline.common.params import block, load_params

    p = argparse.ArgumentParser(prog="python -m pipeline.sim.flyability_study", description=__doc__.split("\n\n")[0])
    p.add_argument("--draws", type=int, default=1024)
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--hover-s", type=float, default=15.0, help="hover after the mission start (s)")
    p.add_argument("--airframe", default=None)
    p.add_argument("--params", default=None, help="params.yaml to read (default: the project's)")
    args = p.parse_args(argv)
    params = load_params(args.params)
    print(study(block(params, "simulate"), block(params, "airframes"), args.draws, args.seed, args.hover_s,
                args.airframe))
    return 0


if __name__ == "__main__":
    sys.exit(main())
