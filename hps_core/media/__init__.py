"""Images, audio and video files: reading frames, the audio track, writing MP4s."""
