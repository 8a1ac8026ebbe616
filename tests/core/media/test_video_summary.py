"""hps_core.media.video_summary: what `hps inspect` says about a video file."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from hps_core.errors import InputError
from hps_core.media.video_summary import VIDEO_SUFFIXES, format_video_summary, summarize_video

av = pytest.importorskip("av")

RATE = Fraction(30000, 1001)
FRAMES = 45
WIDTH, HEIGHT = 64, 48
AUDIO_RATE = 16000


def write_video(path: Path, codec: str = "mpeg4", audio: str | None = None, frames: int = FRAMES) -> Path:
    """A small test video: ``frames`` frames at 30000/1001 fps, and 1.5 s of mono ``audio``."""
    container = av.open(str(path), "w")
    video = container.add_stream(codec, rate=RATE)
    video.width, video.height, video.pix_fmt = WIDTH, HEIGHT, "yuv420p"
    sound = None
    if audio is not None:
        sound = container.add_stream(audio, rate=AUDIO_RATE)
        sound.layout = "mono"
    for i in range(frames):
        image = np.full((HEIGHT, WIDTH, 3), (i * 5) % 256, dtype=np.uint8)
        for packet in video.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
            container.mux(packet)
    for packet in video.encode():
        container.mux(packet)
    if sound is not None:
        pcm = audio.startswith("pcm")
        size = sound.codec_context.frame_size or 1024
        for start in range(0, int(AUDIO_RATE * 1.5), size):
            t = (start + np.arange(size)) / AUDIO_RATE
            wave = 0.1 * np.sin(2 * np.pi * 440 * t)
            data = (wave * 32767).astype(np.int16) if pcm else wave.astype(np.float32)
            frame = av.AudioFrame.from_ndarray(data[None], format="s16" if pcm else "fltp", layout="mono")
            frame.sample_rate, frame.pts = AUDIO_RATE, start
            for packet in sound.encode(frame):
                container.mux(packet)
        for packet in sound.encode():
            container.mux(packet)
    container.close()
    return path


def check_video_fields(summary: dict, path: Path, container: str, codec: str):
    assert summary["file"] == str(path)
    assert summary["format"] == "video"
    assert summary["container"] == container
    assert summary["codec"] == codec
    assert (summary["width"], summary["height"]) == (WIDTH, HEIGHT)
    assert summary["fps"] == pytest.approx(30000 / 1001, abs=1e-9)
    assert summary["frames"] == FRAMES
    assert summary["duration_s"] == pytest.approx(FRAMES * 1001 / 30000, abs=0.002)
    json.dumps(summary)  # `hps inspect --json` prints it


@pytest.mark.parametrize(
    "suffix, container, codec, audio",
    [
        (".mp4", "mp4", "mpeg4", "aac"),
        (".mov", "mov", "h264", "pcm_s16le"),
        (".mkv", "matroska", "mpeg4", "pcm_s16le"),  # no frame count in the header: packets are counted
        (".avi", "avi", "mpeg4", "pcm_s16le"),
    ],
)
def test_video_with_mono_audio(tmp_path, suffix, container, codec, audio):
    if codec not in av.codecs_available:
        pytest.skip(f"this ffmpeg has no {codec} encoder")
    path = write_video(tmp_path / f"clip{suffix}", codec=codec, audio=audio)
    summary = summarize_video(path)
    check_video_fields(summary, path, container, codec)
    assert summary["audio"] is True
    assert summary["audio_codec"] == audio
    assert summary["audio_rate"] == AUDIO_RATE
    assert summary["audio_channels"] == 1
    text = format_video_summary(summary)
    assert text.splitlines()[0] == str(path)
    assert f"video ({container}, {codec})" in text
    assert "64 x 48" in text and "45 at 29.970 fps (1.50" in text
    assert f"{audio}, 16,000 Hz, mono" in text


@pytest.mark.parametrize("suffix, container", [(".mp4", "mp4"), (".mkv", "matroska")])
def test_video_without_audio(tmp_path, suffix, container):
    path = write_video(tmp_path / f"silent{suffix}")
    summary = summarize_video(path)
    check_video_fields(summary, path, container, "mpeg4")
    assert summary["audio"] is False
    assert summary["audio_codec"] is None and summary["audio_rate"] is None and summary["audio_channels"] is None
    assert "audio:    none" in format_video_summary(summary)


def test_suffixes():
    assert set(VIDEO_SUFFIXES) == {".mp4", ".mov", ".mkv", ".avi"}


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="does not exist") as info:
        summarize_video(tmp_path / "nope.mp4")
    assert info.value.source == str(tmp_path / "nope.mp4")


def test_empty_file(tmp_path):
    path = tmp_path / "empty.mp4"
    path.write_bytes(b"")
    with pytest.raises(InputError, match="empty") as info:
        summarize_video(path)
    assert info.value.source == str(path)


def test_not_a_video(tmp_path):
    path = tmp_path / "notes.mp4"
    path.write_text("this is not a video\n" * 50)
    with pytest.raises(InputError) as info:
        summarize_video(path)
    assert info.value.source == str(path)


def test_directory(tmp_path):
    folder = tmp_path / "clip.mp4"
    folder.mkdir()
    with pytest.raises(InputError, match="not a file"):
        summarize_video(folder)


def test_audio_only_file_has_no_video_stream(tmp_path):
    path = tmp_path / "sound.mkv"
    container = av.open(str(path), "w")
    sound = container.add_stream("pcm_s16le", rate=AUDIO_RATE)
    sound.layout = "mono"
    frame = av.AudioFrame.from_ndarray(np.zeros((1, 1600), dtype=np.int16), format="s16", layout="mono")
    frame.sample_rate, frame.pts = AUDIO_RATE, 0
    for packet in sound.encode(frame):
        container.mux(packet)
    for packet in sound.encode():
        container.mux(packet)
    container.close()
    with pytest.raises(InputError, match="no video stream") as info:
        summarize_video(path)
    assert info.value.source == str(path)
