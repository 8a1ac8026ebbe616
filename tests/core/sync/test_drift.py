"""`hps sync --drift-report` (the supplementary's Figure 2) on a synthetic one-hour pair: the
head camera's audio with a clap every 5 minutes, and the IMU reduced to the hands'
accelerations (a hand-acceleration NPZ) on a clock that drifts by a known rate."""

import json
import wave

import numpy as np
import pytest
from helpers import run_hps
from scipy import signal

from hps_core.errors import InputError
from hps_core.sync.drift import drift_report
from hps_core.synth.xsens_export import clap_spikes

AUDIO_RATE, IMU_RATE = 8000, 60.0
OFFSET_S, DRIFT_MS_PER_HOUR = 2.5, 87.0


def write_pair(folder, clap_video_s, seconds=3630.0, seed=0):
    """sound.wav (room tone and claps at ``clap_video_s``) and hands.npz (the same claps on
    the IMU clock: imu = OFFSET_S + (1 + drift) * video, with arm swing and sensor noise)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * AUDIO_RATE)
    audio = rng.standard_normal(n).astype(np.float32) * 0.01
    band = signal.butter(2, [600.0, 3500.0], btype="bandpass", fs=AUDIO_RATE, output="sos")
    t = np.arange(int(0.05 * AUDIO_RATE)) / AUDIO_RATE
    envelope = np.where(t < 0.0003, t / 0.0003, np.exp(-(t - 0.0003) / 0.005))
    for tc in clap_video_s:
        burst = signal.sosfilt(band, rng.standard_normal(len(t))) * envelope
        i = int(round(tc * AUDIO_RATE))
        audio[i : i + len(t)] += (0.5 * burst / np.abs(burst).max()).astype(np.float32)
    with wave.open(str(folder / "sound.wav"), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(AUDIO_RATE)
        w.writeframes((np.clip(audio, -1, 1) * 32767).astype("<i2").tobytes())

    scale = 1.0 + DRIFT_MS_PER_HOUR / 3.6e6
    times = np.arange(0.0, seconds + OFFSET_S, 1.0 / IMU_RATE)
    swing = 3.0 * np.sin(2 * np.pi * 0.9 * times)[:, None, None] * np.array([[1.0, 0.2, 0.0], [-1.0, -0.2, 0.0]])
    hands = swing + rng.normal(0.0, 0.3, (len(times), 2, 3))
    hands += clap_spikes(times, OFFSET_S + scale * np.asarray(clap_video_s), rng)
    np.savez(folder / "hands.npz", times_s=times, hand_acceleration=hands)
    return folder / "sound.wav", folder / "hands.npz"


@pytest.mark.slow
def test_one_hour_with_claps_every_5_minutes_recovers_the_drift(tmp_path):
    claps = 20.0 + 300.0 * np.arange(12)  # 20 s, 5:20, ..., 55:20
    audio, hands = write_pair(tmp_path, claps)
    out = tmp_path / "sync.json"
    result = run_hps("sync", "--video", str(audio), "--imu", str(hands), "--out", str(out), "--drift-report")
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "drift_report.json").read_text())
    assert len(report["drift_ms"]) == 12 and report["drift_ms"][0] == 0.0
    assert abs(report["drift_ms_per_hour"] - DRIFT_MS_PER_HOUR) < 2.0, report
    expected_last = DRIFT_MS_PER_HOUR * (claps[-1] - claps[0]) / 3600.0  # 80 ms at 55 minutes
    # Each clap is timed to a few ms (IMU at 60 Hz), the first one included, which shifts them all.
    assert abs(report["drift_ms"][-1] - expected_last) < 6.0
    assert report["residual_ms"] < 4.0 and abs(report["duration_min"] - 55.0) < 0.01
    assert (tmp_path / "drift_report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    sync = json.loads(out.read_text())
    assert abs(sync["drift_ms_per_hour"] - DRIFT_MS_PER_HOUR) < 2.0 and abs(sync["offset_s"] - OFFSET_S) < 0.005


def test_drift_report_needs_two_claps_and_fits_through_the_first():
    with pytest.raises(InputError, match="at least two matched claps, found 1"):
        drift_report([(10.0, 12.0)])
    # Claps 10 minutes apart drifting 2 ms each: 12 ms per hour, exactly.
    pairs = [(60.0 + 600.0 * k, 62.5 + 600.0 * k + 0.002 * k) for k in range(5)]
    report = drift_report(pairs)
    assert np.allclose(report.drift_ms, [0.0, 2.0, 4.0, 6.0, 8.0])
    assert abs(report.drift_ms_per_hour - 12.0) < 1e-6 and report.residual_ms < 1e-6


def test_a_single_clap_or_a_bad_hand_file_exits_2(tmp_path):
    audio, hands = write_pair(tmp_path, [5.0], seconds=20.0)
    result = run_hps(
        "sync", "--video", str(audio), "--imu", str(hands), "--out", str(tmp_path / "s.json"), "--drift-report"
    )
    assert result.returncode == 2
    assert "needs at least two matched claps" in result.stderr and "s.json" in result.stderr
    assert (tmp_path / "s.json").exists() and not (tmp_path / "drift_report.json").exists()
    np.savez(tmp_path / "bad.npz", times_s=np.arange(5.0))
    result = run_hps(
        "sync", "--video", str(audio), "--imu", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "t.json")
    )
    assert result.returncode == 2 and "bad.npz: a hand-acceleration NPZ needs" in result.stderr
    assert not (tmp_path / "t.json").exists()
