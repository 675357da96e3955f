"""Camera frames to MP4 and back, through PyAV (FFmpeg).

H.264 (libx264), yuv420p, constant frame rate, timestamps = frame_index / fps. A short GOP keeps random
access (a BC data loader seeks to single frames) cheap. x264 runs single-threaded so the same frames give
the same bytes.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

CODEC = "libx264"
PIX_FMT = "yuv420p"
GOP = 10
CRF = 20


def encode(frames: NDArray[np.uint8], path: Path, fps: float) -> Path:
    """Write (N, H, W, 3) uint8 RGB frames as an MP4 file."""
    import av

    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be (N, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    n, h, w, _ = frames.shape
    rate = Fraction(fps).limit_denominator(1000)
    with av.open(str(path), mode="w", format="mp4") as container:
        stream = container.add_stream(CODEC, rate=rate)
        assert isinstance(stream, av.VideoStream)
        stream.width, stream.height, stream.pix_fmt = w, h, PIX_FMT
        stream.codec_context.time_base = 1 / rate
        stream.options = {"crf": str(CRF), "g": str(GOP), "threads": "1", "preset": "veryfast"}
        stream.thread_count = 1
        for i in range(n):
            frame = av.VideoFrame.from_ndarray(frames[i], format="rgb24")
            frame.pts = i
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def decode(path: Path, start: int = 0, stop: int | None = None) -> NDArray[np.uint8]:
    """Frames [start, stop) of an MP4 file as (N, H, W, 3) uint8 RGB (frame indices, not seconds)."""
    import av

    out: list[NDArray[np.uint8]] = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        rate = stream.average_rate or stream.guessed_rate
        time_base = stream.time_base
        if rate is None or time_base is None:
            raise ValueError(f"{path}: the video stream has no frame rate")
        if start > 0:
            container.seek(int(start / rate / time_base), stream=stream, backward=True, any_frame=False)
        for frame in container.decode(stream):
            index = round(float(frame.pts * time_base * rate)) if frame.pts is not None else len(out)
            if index < start:
                continue
            if stop is not None and index >= stop:
                break
            out.append(np.asarray(frame.to_ndarray(format="rgb24"), dtype=np.uint8))
    if not out:
        return np.zeros((0, 0, 0, 3), dtype=np.uint8)
    return np.stack(out)


def frame_count(path: Path) -> int:
    import av

    with av.open(str(path)) as container:
        return sum(1 for _ in container.decode(video=0))
