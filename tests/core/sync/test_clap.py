"""Clap sync: claps found in audio and hand accelerations, matched, and a clock line fitted.

Every signal is generated here with a fixed seed: claps (broadband bursts with a sharp
attack and an exponential decay) in white and pink noise and in speech-like audio
(voiced pulse trains at 100-250 Hz with syllable-rate modulation, plus fricatives);
hands swinging while walking, with heel-strike shocks, and clapping. The video tests
write small files with PyAV and read them back.
"""

import av  # noqa: E402  (a dependency: CI must not skip these)
import numpy as np
import pytest
from helpers.signals import clap_burst, half_sine, pink_noise, rms, speech, walking_hands, white_noise, write_video

from hps_core.errors import InputError
from hps_core.media.audio import read_audio, video_frame_times
from hps_core.sync.clap import Clap, ClockFit, SyncError, detect_audio_claps, detect_imu_claps, fit_clock, manual_clap

# --------------------------------------------------------------------------- audio


@pytest.mark.parametrize("noise", ["white", "pink"])
@pytest.mark.parametrize("rate", [48000, 16000])
def test_a_clap_in_noise_is_found_within_a_millisecond(noise, rate):
    rng = np.random.default_rng(11 if noise == "white" else 12)
    n = 4 * rate
    background = 0.02 * (white_noise(rng, n) if noise == "white" else pink_noise(rng, n))
    t0 = 2.3456789  # between samples at either rate
    x = background + clap_burst(rng, rate, t0, n, rms=10 ** (20 / 20) * rms(background))  # 20 dB SNR
    claps = detect_audio_claps(x, rate)
    assert len(claps) == 1
    assert abs(claps[0].time_s - t0) < 1e-3
    assert claps[0].strength > 15.0
    assert detect_audio_claps(background, rate) == []


@pytest.mark.parametrize("rate", [48000, 16000])
def test_speech_gives_no_clap_and_a_clap_inside_speech_is_found(rate):
    for seed in range(3):
        rng = np.random.default_rng(100 + seed)
        n = 6 * rate
        talk = 0.1 * speech(rng, rate, n) + 0.001 * white_noise(rng, n)
        assert detect_audio_claps(talk, rate) == [], f"seed {seed}: speech taken for a clap"
        # The clap lands in the loudest 100 ms of the speech, 20 dB above its RMS.
        loud = np.convolve(talk**2, np.ones(rate // 10), mode="same")
        t0 = (rate + np.argmax(loud[rate:-rate])) / rate + rng.uniform(0, 1 / rate)
        claps = detect_audio_claps(talk + clap_burst(rng, rate, t0, n, rms=10 * rms(talk)), rate)
        assert len(claps) == 1, f"seed {seed}: {claps}"
        assert abs(claps[0].time_s - t0) < 1e-3


def test_several_claps_are_all_found():
    rate, rng = 48000, np.random.default_rng(5)
    n = 12 * rate
    background = 0.01 * pink_noise(rng, n)
    times = np.array([0.5123, 1.9876, 4.00001, 7.31, 11.2])
    x = background.copy()
    for t0, level_db in zip(times, [30, 20, 25, 35, 22]):
        x += clap_burst(rng, rate, t0, n, rms=10 ** (level_db / 20) * rms(background), tau=rng.uniform(0.002, 0.006))
    claps = detect_audio_claps(x, rate)
    assert len(claps) == len(times)
    assert np.abs(np.array([c.time_s for c in claps]) - times).max() < 1e-3
    # Closer than min_separation_s, the weaker of two claps gives way.
    assert len(detect_audio_claps(x, rate, min_separation_s=2.5)) == 4


def test_audio_without_a_clap_is_a_sync_error_naming_the_stream():
    rate, rng = 16000, np.random.default_rng(8)
    n = 5 * rate
    audio = 0.1 * speech(rng, rate, n) + 0.01 * pink_noise(rng, n)
    claps = detect_audio_claps(audio, rate)
    assert claps == []
    with pytest.raises(SyncError, match="no clap found") as info:
        fit_clock(claps, [Clap(10.0, 40.0)], video_source="sensors/head.mp4")
    assert info.value.source == "sensors/head.mp4"
    assert isinstance(info.value, InputError)
    with pytest.raises(SyncError, match="video audio: no clap found"):
        fit_clock([], [Clap(10.0, 40.0)])


# --------------------------------------------------------------------------- IMU


@pytest.mark.parametrize("rate", [100, 120, 240])
def test_imu_claps_are_found_within_half_a_sample(rate):
    rng = np.random.default_rng(rate)
    claps_at = np.array([4.1234, 11.5678, 23.0101, 31.7])
    t, acc = walking_hands(rng, rate, 36.0, claps_at)
    claps = detect_imu_claps(t, acc)
    assert len(claps) == len(claps_at)
    assert np.abs(np.array([c.time_s for c in claps]) - claps_at).max() < 0.5 / rate
    assert min(c.strength for c in claps) > 25.0


@pytest.mark.parametrize("rate", [100, 120, 240])
def test_walking_alone_gives_no_imu_clap(rate):
    for seed in range(3):
        t, acc = walking_hands(np.random.default_rng(1000 * seed + rate), rate, 60.0, noise=0.5)
        assert detect_imu_claps(t, acc) == []


def test_a_jolt_moving_both_hands_the_same_way_is_no_clap():
    # A jump landing or a bump: a sharp spike in both hands at once, but in the same
    # direction; the hands did not stop each other.
    rate, rng = 100, np.random.default_rng(3)
    t, acc = walking_hands(rng, rate, 20.0)
    acc[:, :, 2] += 50.0 * half_sine(t, 10.0, 0.03)[:, None]
    assert detect_imu_claps(t, acc) == []


def test_imu_input_problems():
    t = np.arange(100) / 100.0
    with pytest.raises(ValueError, match=r"\(T, H, 3\)"):
        detect_imu_claps(t, np.zeros((100, 2)))
    with pytest.raises(SyncError, match="not strictly increasing"):
        detect_imu_claps(t[::-1], np.zeros((100, 2, 3)))


# --------------------------------------------------------------------------- fitting


def test_sync_end_to_end_with_a_large_unknown_offset():
    # The IMU started 37.3 s before the video: imu_time = video_time + 37.3.
    offset = 37.3
    rate, rng = 16000, np.random.default_rng(21)
    n = 20 * rate
    video_claps_at = np.array([3.0004, 9.5123, 15.2468])
    audio = 0.005 * pink_noise(rng, n) + 0.05 * speech(rng, rate, n)
    for t0 in video_claps_at:
        audio += clap_burst(rng, rate, t0, n, rms=0.5)
    t, acc = walking_hands(rng, 100, 60.0, video_claps_at + offset)
    fit = fit_clock(detect_audio_claps(audio, rate), detect_imu_claps(t, acc))
    assert len(fit.pairs) == 3
    assert abs(fit.offset_s - offset) < 0.003  # a frame is 33 ms
    assert abs(fit.scale - 1.0) < 1e-5
    assert max(abs(r) for r in fit.residuals_s) < 0.005


def _clap_lists(rng, video_times, offset, drift_ms_per_hour, video_noise=0.0003, imu_noise=0.002):
    scale = 1.0 + drift_ms_per_hour / 3.6e6
    imu_times = offset + scale * video_times + rng.normal(0, imu_noise, len(video_times))
    video = [Clap(float(v), 30.0) for v in video_times + rng.normal(0, video_noise, len(video_times))]
    return video, [Clap(float(u), 40.0) for u in imu_times]


def test_an_hour_with_a_clap_every_five_minutes_recovers_the_drift():
    rng = np.random.default_rng(87)
    video_times = 20.0 + np.arange(13) * 300.0 + rng.uniform(-15, 15, 13)
    video, imu = _clap_lists(rng, video_times, offset=-412.7, drift_ms_per_hour=87.0)
    fit = fit_clock(video, imu)
    assert len(fit.pairs) == 13
    assert abs(fit.drift_ms_per_hour - 87.0) < 8.7
    assert abs(fit.offset_s + 412.7) < 0.005
    # The line maps the hour's claps to within a few ms.
    assert np.abs(fit.imu_time(video_times) - np.array([c.time_s for c in imu])).max() < 0.01


def test_missing_and_spurious_claps_do_not_break_the_match():
    rng = np.random.default_rng(9)
    video_times = 20.0 + np.arange(13) * 300.0 + rng.uniform(-15, 15, 13)
    video, imu = _clap_lists(rng, video_times, offset=37.3, drift_ms_per_hour=87.0)
    del video[6]  # a clap the microphone missed
    del imu[0], imu[-1]  # claps outside the IMU recording
    video += [Clap(float(x), 16.0) for x in rng.uniform(0, 3900, 25)]  # a door, a cup, footsteps
    fit = fit_clock(video, imu)
    assert len(fit.pairs) == 10
    assert abs(fit.drift_ms_per_hour - 87.0) < 8.7
    assert abs(fit.imu_time(video_times[6]) - (37.3 + video_times[6] * (1 + 87.0 / 3.6e6))) < 0.01


def test_one_clap_each_gives_the_offset_and_no_drift():
    fit = fit_clock([Clap(1.25, 30.0)], [Clap(40.0, 30.0)])
    assert isinstance(fit, ClockFit)
    assert fit.offset_s == pytest.approx(38.75) and fit.scale == 1.0 and fit.drift_ms_per_hour == 0.0
    assert fit.pairs == [(1.25, 40.0)] and fit.residuals_s == [0.0]
    assert fit.video_time(fit.imu_time(3.0)) == pytest.approx(3.0)


def test_one_clap_takes_the_expected_drift():
    """A capture with one clap cannot measure the drift: with the expected 87 ms/h it ends
    an hour within the drift's spread, not 87 ms off."""
    true = 87.0
    video_clap, offset = 2.0, 12.0
    imu_clap = offset + video_clap * (1 + true / 3.6e6)
    fit = fit_clock([Clap(video_clap, 30.0)], [Clap(imu_clap, 30.0)], drift_ms_per_hour=87.0)
    assert fit.drift_ms_per_hour == pytest.approx(87.0) and fit.scale == pytest.approx(1 + 87.0 / 3.6e6)
    hour = 3600.0
    assert abs(fit.imu_time(hour) - (offset + hour * (1 + true / 3.6e6))) < 1e-4
    assert abs(fit_clock([Clap(video_clap, 30.0)], [Clap(imu_clap, 30.0)]).imu_time(hour) - fit.imu_time(hour)) > 0.08


def test_claps_close_together_do_not_invent_a_drift():
    # Three claps in 10 s with 2 ms of timing noise: a free line would read a drift of
    # hundreds of ms an hour into the noise; the drift prior keeps it near zero.
    rng = np.random.default_rng(4)
    video, imu = _clap_lists(rng, np.array([5.0, 9.0, 14.0]), offset=12.0, drift_ms_per_hour=0.0)
    fit = fit_clock(video, imu)
    assert len(fit.pairs) == 3
    assert abs(fit.drift_ms_per_hour) < 20.0
    assert abs(fit.offset_s - 12.0) < 0.005


def test_ambiguous_and_unmatched_claps_are_sync_errors():
    one_imu = [Clap(50.0, 30.0)]
    two_video = [Clap(1.0, 30.0), Clap(11.0, 30.0)]
    with pytest.raises(SyncError, match="ambiguous") as info:
        fit_clock(two_video, one_imu)
    assert info.value.source == "clap matching"
    # A bound on the offset settles it.
    assert fit_clock(two_video, one_imu, max_offset_s=45.0).offset_s == pytest.approx(39.0)
    with pytest.raises(SyncError, match="max_offset_s"):
        fit_clock(two_video, one_imu, max_offset_s=5.0)
    # Periodic claps with a shift of one period possible either way.
    with pytest.raises(SyncError, match="ambiguous"):
        fit_clock([Clap(t, 30.0) for t in (0.0, 10.0, 20.0)], [Clap(t, 30.0) for t in (100.0, 110.0)])
    # No interval agrees between the streams.
    with pytest.raises(SyncError, match="no two claps are spaced alike"):
        fit_clock([Clap(t, 30.0) for t in (10.0, 20.0, 30.0)], [Clap(t, 30.0) for t in (5.0, 17.0, 40.0)])
    with pytest.raises(SyncError, match="IMU hands: no clap found"):
        fit_clock(two_video, [])


def test_manual_clap():
    clap = manual_clap(12.5)
    assert clap.time_s == 12.5 and clap.strength == float("inf")
    assert fit_clock([manual_clap(2.0)], [manual_clap(39.3)]).offset_s == pytest.approx(37.3)
    with pytest.raises(ValueError):
        manual_clap(float("nan"))


# --------------------------------------------------------------------------- files


def _clap_audio(rate, seconds, t0, seed):
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    return (0.01 * pink_noise(rng, n) + clap_burst(rng, rate, t0, n, rms=0.3)).astype(np.float32)


@pytest.mark.parametrize("container,acodec", [("mp4", "aac"), ("mkv", "pcm_s16le")])
def test_a_clap_in_a_video_file_is_found_on_the_video_clock(tmp_path, container, acodec):
    path = tmp_path / f"head.{container}"
    t0 = 1.2345678
    write_video(path, _clap_audio(48000, 3.0, t0, seed=31), 48000, acodec=acodec)

    samples, rate = read_audio(path)
    assert rate == 48000.0 and samples.dtype == np.float32 and np.abs(samples).max() <= 1.0
    assert abs(len(samples) / rate - 3.0) < 0.03
    claps = detect_audio_claps(samples, rate)
    assert len(claps) == 1 and abs(claps[0].time_s - t0) < 0.002

    samples16, rate16 = read_audio(path, target_rate=16000)
    assert rate16 == 16000.0
    claps16 = detect_audio_claps(samples16, rate16)
    assert len(claps16) == 1 and abs(claps16[0].time_s - t0) < 0.002

    times, fps = video_frame_times(path)
    assert fps == pytest.approx(30000 / 1001)
    assert len(times) == 90
    assert times[0] == pytest.approx(0.0, abs=1e-4)
    assert np.abs(np.diff(times) - 1001 / 30000).max() < 1e-9


def test_a_late_audio_track_with_a_gap_keeps_its_times(tmp_path):
    path = tmp_path / "late.mkv"
    rate, t0 = 48000, 1.5
    # The sound starts 0.25 s into the file and loses a 0.1 s packet run before the clap.
    write_video(
        path,
        _clap_audio(rate, 2.5, t0, seed=32),
        rate,
        acodec="pcm_s16le",
        audio_start=rate // 4,
        drop=range(int(0.5 * rate), int(0.6 * rate)),
    )
    samples, rate_read = read_audio(path, target_rate=16000)
    claps = detect_audio_claps(samples, rate_read)
    assert len(claps) == 1 and abs(claps[0].time_s - (t0 + 0.25)) < 0.002
    assert np.abs(samples[: int(0.2 * rate_read)]).max() == 0.0  # silence before the track starts


def test_file_problems_are_input_errors_naming_the_file(tmp_path):
    silent = tmp_path / "silent.mp4"
    write_video(silent, None, 48000, frames=10)
    with pytest.raises(InputError, match="has no audio stream") as info:
        read_audio(silent)
    assert str(silent) in str(info.value)
    assert len(video_frame_times(silent)[0]) == 10

    missing = tmp_path / "missing.mp4"
    with pytest.raises(InputError, match="does not exist") as info:
        read_audio(missing)
    assert info.value.source == str(missing)
    with pytest.raises(InputError, match="does not exist"):
        video_frame_times(missing)

    junk = tmp_path / "junk.mp4"
    junk.write_text("not a video")
    with pytest.raises(InputError, match="cannot be opened") as info:
        read_audio(junk)
    assert info.value.source == str(junk)

    sound_only = tmp_path / "sound.mka"
    out = av.open(str(sound_only), "w")
    stream = out.add_stream("pcm_s16le", rate=8000, layout="mono")
    frame = av.AudioFrame.from_ndarray(np.zeros((1, 800), np.int16), format="s16", layout="mono")
    frame.sample_rate, frame.pts = 8000, 0
    out.mux(stream.encode(frame))
    out.mux(stream.encode())
    out.close()
    with pytest.raises(InputError, match="has no video stream"):
        video_frame_times(sound_only)
