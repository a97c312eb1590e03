"""A recorded facecast session drawn as one PNG: parameters, tracking status, losses, latency.

Panels, top to bottom: the 20 expression parameters grouped by feature (left
brow, right brow, mouth corners, lips; h solid, v dashed), the tracking status
with predicted markers and lost frames, and the latency series the log has.
Needs matplotlib (``pip install 'facecast[plot]'``); ``scripts/plot_session.py``
is its command line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from animation_client.playback.session_log import Session

GROUPS = (
    ("image-left brow (your right)", (2, 3, 4), ("outer m2", "middle m3", "inner m4")),
    ("image-right brow (your left)", (5, 6, 7), ("inner m5", "middle m6", "outer m7")),
    ("mouth corners", (10, 11), ("left m10", "right m11")),
    ("lips", (12, 13), ("top m12", "bottom m13")),
)
STATUS_COLOURS = {"calibrated": "#1f77b4", "tracked": "#2ca02c", "searching": "#ff7f0e", "dropped": "#d62728"}


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise SystemExit(
            "plot_session: matplotlib is not installed; install the plot extra: "
            "pip install 'facecast[plot]' (or pip install matplotlib)"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot(s: Session, out: Path, title: str | None = None) -> Path:
    """Draw ``s`` into the PNG ``out`` (its folder is made) and return ``out``.

    Needs matplotlib; SystemExit with the command that installs it when it is missing.
    """
    plt = _pyplot()
    t = np.asarray(s.t_s)
    p = s.params_array()
    has_lat = bool(s.latency_ms)
    n_rows = len(GROUPS) + 1 + (1 if has_lat else 0)
    ratios = [3] * len(GROUPS) + [1.3] + ([2] if has_lat else [])
    fig, axes = plt.subplots(
        n_rows,
        1,
        figsize=(13, 2.0 * sum(ratios) / 2.2 + 1.5),
        sharex=True,
        gridspec_kw={"height_ratios": ratios},
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (name, markers, labels) in zip(axes, GROUPS):
        for k, (m, label) in enumerate(zip(markers, labels)):
            c = colours[k % len(colours)]
            ax.plot(t, p[:, m, 0], color=c, lw=1.0, label=f"{label} h")
            ax.plot(t, p[:, m, 1], color=c, lw=1.0, ls="--", label=f"{label} v")
        ax.set_ylim(-1.05, 1.05)
        ax.axhline(0, color="0.7", lw=0.5)
        ax.set_ylabel(name)
        ax.legend(loc="upper right", fontsize=7, ncol=len(markers), frameon=False)
        for c in s.calibrations:
            ax.axvline(c, color="#1f77b4", lw=0.8, alpha=0.6)

    ax = axes[len(GROUPS)]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1 / 30
    for status, colour in STATUS_COLOURS.items():
        idx = [i for i, st in enumerate(s.status) if st == status]
        if idx:
            ax.broken_barh([(t[i], dt) for i in idx], (2, 0.8), color=colour, label=f"{status} ({len(idx)})")
    pred = np.array([pr.sum() for pr in s.predicted]) if s.predicted else np.zeros(0)
    pi = np.nonzero(pred)[0]
    ax.vlines(
        t[pi],
        1,
        1 + np.minimum(pred[pi], 4) / 5,
        color="#9467bd",
        label=f"frames with predicted markers ({len(pi)})",
    )
    lost = np.asarray(s.lost_before)
    li = np.nonzero(lost)[0]
    ax.vlines(t[li], 0, 0.8, color="#d62728", label=f"lost before frame ({int(lost.sum())} frames)")
    ax.set_yticks([0.4, 1.4, 2.4], ["lost", "predicted", "status"])
    ax.set_ylim(-0.1, 3.0)
    ax.legend(loc="upper right", fontsize=7, ncol=4, frameon=False, bbox_to_anchor=(1, 1.35))

    if has_lat:
        ax = axes[-1]
        for name, series in s.latency_ms.items():
            v = np.asarray(series, float)
            ok = ~np.isnan(v)
            if ok.any():
                p50, p99 = np.percentile(v[ok], [50, 99])
                ax.plot(t, v, lw=0.8, label=f"{name}: p50 {p50:.1f} ms, p99 {p99:.1f} ms")
        ax.set_ylabel("latency, ms")
        ax.legend(loc="upper right", fontsize=7, frameon=False)
    axes[-1].set_xlabel("capture time, s")
    fig.suptitle(title or f"{Path(s.source).name}: {len(s)} frames ({s.kind})", fontsize=11)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
