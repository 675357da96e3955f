"""Camera frames to MP4 and back, through PyAV (FFmpeg).

H.264 (libx264), yuv420p, constant frame rate, timestamps = frame_index / fps. A short GOP keeps random
access (a BC data loader seeks to single frames) cheap.

The same frames give the same bytes: RGB → YUV 4:2:0 is done here in integer numpy (``rgb_to_yuv420p``,
BT.601 limited range, the matrix FFmpeg assumes for untagged video), not by swscale, whose threading
(PyAV ≥ 17 defaults to a slice thread per CPU) and filters vary with PyAV/FFmpeg build and machine, and
whose frame buffers carry uninitialised row padding; every byte of the frame handed to the encoder,
padding included, is set here; x264 runs on one thread; and without B-frames, since x264's MB-tree over
B-frames reads uninitialised memory (see ``X264_OPTIONS``). No B-frames also means decode order is display
order.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    import av

CODEC = "libx264"
PIX_FMT = "yuv420p"
GOP = 10
CRF = 20
# threads=1: no frame, slice or lookahead threads. bframes=0: x264 165's MB-tree pass over B-frames reads
# uninitialised stack memory (valgrind: "use of uninitialised value" under x264_encoder_encode, gone with
# bframes=0 or mbtree=0), which made the same frames give different bytes now and then.
X264_OPTIONS = {
    "crf": str(CRF), "g": str(GOP), "threads": "1", "preset": "veryfast", "x264-params": "bframes=0",
}  # fmt: skip

# BT.601 limited range (Y in 16..235, Cb/Cr in 16..240) in 16-bit fixed point: round(coefficient * 2**16)
# for 8-bit R, G, B. Integer arithmetic gives the same result on every CPU and numpy build.
_SHIFT = 16
_Y = (16829, 33039, 6416)  # 0.256788, 0.504129, 0.097906 (sum 219/255)
_CB = (-9714, -19070, 28784)  # -0.148223, -0.290993, 0.439216 (sum 0)
_CR = (28784, -24103, -4681)  # 0.439216, -0.367788, -0.071427 (sum 0)


def rgb_to_yuv420p(rgb: NDArray[np.uint8]) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.uint8]]:
    """An (H, W, 3) uint8 RGB frame (H, W even) as its Y (H, W), Cb and Cr (H/2, W/2) planes, BT.601 limited
    range; each chroma sample is its 2×2 block's mean colour converted, exactly in integers."""
    r, g, b = (rgb[..., k].astype(np.int32) for k in range(3))
    y = (_Y[0] * r + _Y[1] * g + _Y[2] * b + (1 << (_SHIFT - 1))) >> _SHIFT
    # 4 × each 2×2 block's mean, the 4 divided out in the chroma shift
    r4, g4, b4 = (c[0::2, 0::2] + c[0::2, 1::2] + c[1::2, 0::2] + c[1::2, 1::2] for c in (r, g, b))
    half = 1 << (_SHIFT + 1)
    cb = (_CB[0] * r4 + _CB[1] * g4 + _CB[2] * b4 + half) >> (_SHIFT + 2)
    cr = (_CR[0] * r4 + _CR[1] * g4 + _CR[2] * b4 + half) >> (_SHIFT + 2)
    return (y + 16).astype(np.uint8), (cb + 128).astype(np.uint8), (cr + 128).astype(np.uint8)


def yuv420p_frame(rgb: NDArray[np.uint8]) -> av.VideoFrame:
    """An RGB frame as a yuv420p ``av.VideoFrame`` with every buffer byte written (row padding zeroed), so
    nothing the encoder may read is left over from an earlier allocation."""
    import av

    h, w, _ = rgb.shape
    frame = av.VideoFrame(w, h, PIX_FMT)
    for plane, data in zip(frame.planes, rgb_to_yuv420p(rgb), strict=True):
        rows = np.frombuffer(memoryview(plane), dtype=np.uint8).reshape(-1, plane.line_size)  # the buffer itself
        rows[:, data.shape[1] :] = 0
        rows[: data.shape[0], : data.shape[1]] = data
        rows[data.shape[0] :] = 0
    return frame


def encode(frames: NDArray[np.uint8], path: Path, fps: float) -> Path:
    """Write (N, H, W, 3) uint8 RGB frames (H, W even, as 4:2:0 needs) as an MP4 file, the same bytes for the
    same frames."""
    import av

    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be (N, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    n, h, w, _ = frames.shape
    if h % 2 or w % 2:
        raise ValueError(f"frames must have an even height and width for {PIX_FMT}, got {h}x{w}")
    rate = Fraction(fps).limit_denominator(1000)
    with av.open(str(path), mode="w", format="mp4") as container:
        stream = container.add_stream(CODEC, rate=rate)
        assert isinstance(stream, av.VideoStream)
        stream.width, stream.height, stream.pix_fmt = w, h, PIX_FMT
        stream.codec_context.time_base = 1 / rate
        stream.options = dict(X264_OPTIONS)
        stream.thread_count = 1
        for i in range(n):
            frame = yuv420p_frame(frames[i])  # already the stream's format: PyAV won't reformat it
            frame.pts = i
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


class VideoError(ValueError):
    """A file that is not a readable video: the message names it and says what is wrong."""


def decode(path: Path, start: int = 0, stop: int | None = None) -> NDArray[np.uint8]:
    """Frames [start, stop) of an MP4 file as (N, H, W, 3) uint8 RGB (frame indices, not seconds)."""
    import av

    out: list[NDArray[np.uint8]] = []
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise VideoError(f"{path}: no video stream")
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            rate = stream.average_rate or stream.guessed_rate
            time_base = stream.time_base
            if rate is None or time_base is None:
                raise VideoError(f"{path}: the video stream has no frame rate")
            if start > 0:
                container.seek(int(start / rate / time_base), stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                index = round(float(frame.pts * time_base * rate)) if frame.pts is not None else len(out)
                if index < start:
                    continue
                if stop is not None and index >= stop:
                    break
                out.append(np.asarray(frame.to_ndarray(format="rgb24"), dtype=np.uint8))
    except av.FFmpegError as exc:
        raise VideoError(f"{path}: not a readable video ({exc})") from exc
    if not out:
        return np.zeros((0, 0, 0, 3), dtype=np.uint8)
    return np.stack(out)


def frame_count(path: Path) -> int:
    import av

    with av.open(str(path)) as container:
        return sum(1 for _ in container.decode(video=0))
