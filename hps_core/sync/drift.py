"""The clock-drift experiment of the HPS supplementary (its Figure 2): on a long recording
with claps every few minutes, synchronize the IMU and the video on the first clap only and
watch the two clocks drift apart over the later claps.

For the matched clap pairs (video time v_k, IMU time u_k) of :func:`hps_core.sync.clap.fit_clock`,
the drift after a sync on the first clap is ``d_k = (u_k - v_k) - (u_0 - v_0)``: how far a
clap lands from where the first clap's offset puts it. A line through the origin,
``d = rate * (v - v_0)``, gives the drift rate in ms per hour.
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hps_core.atomic import write_atomic
from hps_core.errors import InputError


@dataclass
class DriftReport:
    """video_s: (K,) the claps' video times; drift_ms: (K,) the drift at each after a sync on
    the first (0 at the first); drift_ms_per_hour: the fitted rate; residual_ms: the RMS of
    the points about the line; max_drift_ms: the largest |drift|."""

    video_s: list[float]
    drift_ms: list[float]
    drift_ms_per_hour: float
    residual_ms: float
    max_drift_ms: float
    duration_min: float


def drift_report(pairs, source: str = "clap matching") -> DriftReport:
    """The drift report of matched (video_s, imu_s) clap ``pairs``; InputError (naming
    ``source``) with fewer than two pairs."""
    pairs = sorted((float(v), float(u)) for v, u in pairs)
    if len(pairs) < 2:
        raise InputError(
            source,
            f"the drift report needs at least two matched claps, found {len(pairs)}: "
            "clap every few minutes through the recording",
        )
    v, u = np.array(pairs).T
    drift_s = (u - v) - (u[0] - v[0])
    elapsed = v - v[0]
    rate = float(np.dot(elapsed, drift_s) / np.dot(elapsed, elapsed))  # s per s, through the origin
    residual = drift_s - rate * elapsed
    return DriftReport(
        video_s=v.tolist(),
        drift_ms=(1000.0 * drift_s).tolist(),
        drift_ms_per_hour=rate * 3.6e6,
        residual_ms=float(1000.0 * np.sqrt(np.mean(residual**2))),
        max_drift_ms=float(1000.0 * np.abs(drift_s).max()),
        duration_min=float(elapsed[-1] / 60.0),
    )


def plot_drift_png(report: DriftReport, title: str = "") -> bytes:
    """A PNG like the supplementary's Figure 2: the drift (ms) at each clap over the
    recording's time (min), and the fitted line."""
    import matplotlib  # matplotlib: heavy, only to plot  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: heavy, only to plot  # noqa: PLC0415

    minutes = (np.array(report.video_s) - report.video_s[0]) / 60.0
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    ax.plot(minutes, report.drift_ms, "o", color="tab:blue", label="claps")
    line = np.array([0.0, max(minutes[-1], 1e-9)])
    ax.plot(
        line,
        line * 60.0 * report.drift_ms_per_hour / 3600.0,
        "-",
        color="tab:red",
        label=f"fit: {report.drift_ms_per_hour:.1f} ms/h",
    )
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("time since the first clap (min)")
    ax.set_ylabel("IMU - video drift (ms)")
    ax.set_title(title or "time drift after synchronizing on the first clap")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def write_drift_report(report: DriftReport, json_path: Path, title: str = "") -> tuple[Path, Path]:
    """``json_path`` and the PNG beside it (same stem), each written atomically."""

    json_path = Path(json_path)
    png_path = json_path.with_suffix(".png")
    write_atomic(json_path, json.dumps(asdict(report), indent=2) + "\n")
    write_atomic(png_path, plot_drift_png(report, title))
    return json_path, png_path
