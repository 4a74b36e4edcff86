"""Report figures (PNG, matplotlib's Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def class_names(n_classes: int) -> list[str]:
    return ["healthy"] + [f"M{i}" for i in range(1, n_classes)]


def confusion_figure(cm, path, title: str) -> None:
    cm = np.asarray(cm, dtype=float)
    rows = cm.sum(axis=1, keepdims=True)
    norm = np.divide(cm, rows, out=np.zeros_like(cm), where=rows > 0)
    names = class_names(len(cm))
    fig, ax = plt.subplots(figsize=(5.2, 4.6), dpi=110)
    im = ax.imshow(norm, vmin=0, vmax=1, cmap="Blues")
    for i in range(len(cm)):
        for j in range(len(cm)):
            ax.text(j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=7,
                    color="white" if norm[i, j] > 0.5 else "black")
    ax.set_xticks(range(len(cm)), names)
    ax.set_yticks(range(len(cm)), names)
    ax.set_xlabel("predicted")
    ax.set_ylabel("actual")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def noise_figure(curves: dict[str, list[dict]], path) -> None:
    """Balanced accuracy against noise level (fraction of the signal's std), one line per model."""
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    for name, pts in curves.items():
        ax.plot([100 * p["level"] for p in pts], [p["balanced_accuracy"] for p in pts], marker="o", label=name)
    ax.set_xlabel("noise level (% of the signal's std)")
    ax.set_ylabel("balanced accuracy")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def loss_figure(history: list[dict], path) -> None:
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    ax.plot([h["epoch"] for h in history], [h["train_loss"] for h in history], label="train")
    ax.plot([h["epoch"] for h in history], [h["val_loss"] for h in history], label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("next-step MSE (normalised)")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def flights_figure(flights: list[dict], path) -> None:
    """Like the thesis's Fig. 3.2: body rates of one test flight per motor, fault onset and the
    detector's first right detection marked. Each item: t (s), rates (T, 3) rad/s, motor,
    onset_s, detect_s (None when missed), flight_id."""
    n = max(len(flights), 1)
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.9 * n), dpi=100, sharex=False, squeeze=False)
    for ax, f in zip(axes[:, 0], flights):
        for k, name in enumerate(("roll", "pitch", "yaw")):
            ax.plot(f["t"], f["rates"][:, k], lw=0.9, label=f"{name} rate")
        ax.axvline(f["onset_s"], color="k", ls="--", lw=1, label="fault onset")
        if f.get("detect_s") is not None:
            ax.axvline(f["detect_s"], color="r", lw=1.2, label="detected")
        ax.set_xlim(max(f["onset_s"] - 1.5, f["t"][0]), min(f["onset_s"] + 1.5, f["t"][-1]))
        ax.set_ylabel("rad/s")
        delay = "missed" if f.get("detect_s") is None else f"{f['delay_steps']} steps"
        ax.set_title(f"motor {f['motor']} ({f['flight_id']}): {delay}", fontsize=9)
    axes[0, 0].legend(fontsize=7, ncol=5, loc="upper left")
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def latency_figure(by_class_ms, path) -> None:
    """Mean latency per window by (actual, predicted) class, like the thesis's Fig. 3.6."""
    m = np.array([[np.nan if v is None else v for v in row] for row in by_class_ms], dtype=float)
    names = class_names(len(m))
    fig, ax = plt.subplots(figsize=(5.2, 4.6), dpi=110)
    im = ax.imshow(m * 1e3, cmap="viridis")
    for i in range(len(m)):
        for j in range(len(m)):
            if np.isfinite(m[i, j]):
                ax.text(j, i, f"{m[i, j] * 1e3:.0f}", ha="center", va="center", fontsize=7, color="w")
    ax.set_xticks(range(len(m)), names)
    ax.set_yticks(range(len(m)), names)
    ax.set_xlabel("predicted")
    ax.set_ylabel("actual")
    ax.set_title("runtime: mean latency per window (us)")
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def soak_figure(case: dict | None, path) -> None:
    """The soak's worst case for the detector, so a person sees why: the rates and their setpoints
    (rad/s, one panel per axis) and the detector's verdicts (the motor each window names and the
    run of windows naming it, against the alarm rule's k) around ``case["t_mark_s"]`` (a false
    alarm, or the longest run). Items: t (s), rates (T, 3), setpoints (T, 3) rad/s, t_windows (s),
    cls, run, k, title, t_mark_s (:func:`pipeline.soak.run.worst_case`). ``case`` None (no flight
    scored): a figure that says so, rather than a stale one."""
    if case is None:
        fig = plt.figure(figsize=(4, 1))
        fig.text(0.5, 0.5, "no flight scored", ha="center")
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
        plt.close(fig)
        return
    t0, t1 = case["t_mark_s"] - 4.0, case["t_mark_s"] + 2.0
    fig, axes = plt.subplots(4, 1, figsize=(8, 7.5), dpi=100, sharex=True)
    t = np.asarray(case["t"])
    for k, name in enumerate(("roll", "pitch", "yaw")):
        ax = axes[k]
        ax.plot(t, case["rates"][:, k], lw=0.9, label=f"{name} rate")
        ax.plot(t, case["setpoints"][:, k], lw=0.9, ls="--", label=f"{name} setpoint")
        ax.set_ylabel("rad/s")
        ax.legend(fontsize=7, loc="upper left")
    ax = axes[3]
    tw = np.asarray(case["t_windows"])
    ax.step(tw, case["cls"], where="post", lw=1.0, label="motor named (0: healthy)")
    ax.step(tw, case["run"], where="post", lw=1.0, label="run of windows naming it")
    ax.axhline(case["k"], color="r", ls=":", lw=1, label=f"k = {case['k']}")
    ax.set_ylabel("verdict")
    ax.legend(fontsize=7, loc="upper left")
    for a in axes:
        a.axvline(case["t_mark_s"], color="k", lw=0.8, alpha=0.6)
    axes[-1].set_xlim(max(t0, t[0]), min(t1, t[-1]))
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(case["title"], fontsize=9)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def recovery_figure(report: dict, path) -> None:
    """Survival rate (top) and median altitude loss (bottom) against the oracle's detection delay
    (ms), per airframe and fault kind, with ``none`` and ``hexfdi`` as markers and hexfdi's measured
    delays (right motor) as a histogram on the same axis. ``report``: reports/recovery.json."""
    surv = report["survival"]
    pools = sorted(s for s in surv if s.startswith("all_"))
    oracles = sorted((float(p[len("oracle_"):]), p) for p in report["policies"] if p.startswith("oracle_"))
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), dpi=100, sharex=True)
    delays = (report.get("hexfdi_delay_ms") or {}).get("values") or []
    xmax = max([d for d, _ in oracles] + list(delays) + [100.0]) * 1.05
    for i, pool in enumerate(pools):
        color = f"C{i}"
        row = surv[pool]
        xs = [d for d, p in oracles if p in row]
        for ax, key in ((axes[0], "survival"), (axes[1], "alt_loss_m_median")):
            ys = [row[p][key] if row[p][key] is not None else np.nan for d, p in oracles if p in row]
            ax.plot(xs, ys, "o-", color=color, lw=1.2, label=f"{pool[4:]} oracle")
            for pol, marker in (("none", "x"), ("hexfdi", "s")):
                if pol in row and row[pol][key] is not None:
                    x = xmax if pol == "none" else (row[pol]["told_delay_ms_median"] or 0.0)
                    ax.plot([x], [row[pol][key]], marker, color=color, ms=8, mfc="none",
                            label=f"{pool[4:]} {pol}" + (" (at its median delay)" if pol == "hexfdi" else " (never told)"))
    if delays:                                 # behind the curves
        ax2 = axes[0].twinx()
        ax2.hist(delays, bins=30, range=(0, xmax), color="0.6", alpha=0.35)
        ax2.set_ylabel("hexfdi's delays, right motor (flights)", fontsize=8)
        ax2.set_zorder(0)
        axes[0].set_zorder(1)
        axes[0].patch.set_visible(False)
    axes[0].set_ylabel("survival rate")
    axes[0].set_ylim(-0.02, 1.02)
    axes[1].set_ylabel("altitude loss, median (m)")
    axes[1].set_xlabel("detection delay after onset (ms); none drawn at the right edge")
    axes[0].legend(fontsize=6, loc="center left", ncol=2)
    axes[0].set_title("Survival against detection delay (oracle), with none, hexfdi and hexfdi's delays", fontsize=9)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def recovery_flights_figure(examples: dict, path) -> None:
    """One faulty flight drawn once per policy: altitude and horizontal track against time, tilt
    (deg), and when the controller was told (the alarm, for hexfdi). ``examples``: {policy:
    FlightResult with its ``response``}."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), dpi=100, sharex=True)
    onset = None
    for i, (pol, r) in enumerate(examples.items()):
        c = f"C{i % 10}"
        t = r.t_s
        onset = r.spec.onset_s
        axes[0].plot(t, -r.pos_m[:, 2], color=c, lw=1, label=pol)
        axes[1].plot(t, np.hypot(r.pos_m[:, 0] - r.pos_m[0, 0], r.pos_m[:, 1] - r.pos_m[0, 1]), color=c, lw=1)
        tilt = np.degrees(np.arccos(np.clip(np.cos(r.euler_rad[:, 0]) * np.cos(r.euler_rad[:, 1]), -1, 1)))
        axes[2].plot(t, tilt, color=c, lw=1)
        told = (r.response or {}).get("told_s", np.inf)
        if np.isfinite(told):
            for ax in axes:
                ax.axvline(told, color=c, ls=":", lw=0.8)
    if onset is not None:
        for ax in axes:
            ax.axvline(onset, color="k", ls="--", lw=0.8)
        axes[-1].set_xlim(max(onset - 2.0, 0.0), max(r.t_s[-1] for r in examples.values()))
        first = next(iter(examples.values()))
        axes[0].set_title(f"{first.spec.flight_id}: motor {first.spec.fault_motor} stops at {onset:.2f} s (dashed); "
                          "dotted: the controller told (hexfdi: its alarm)", fontsize=9)
    axes[0].set_ylabel("altitude (m)")
    axes[1].set_ylabel("horizontal distance (m)")
    axes[2].set_ylabel("tilt (deg)")
    axes[2].set_xlabel("t (s)")
    axes[0].legend(fontsize=7, ncol=3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
