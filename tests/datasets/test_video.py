"""The MP4 encoder: the same frames give the same bytes, and decoding gives back frames close to the input."""

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
from dexfactory.datasets import video
from numpy.typing import NDArray


def noise_frames(n: int, h: int, w: int, seed: int = 1) -> NDArray[np.uint8]:
    """Uniform noise frames: the hardest input for the encoder, where uninitialised reads showed most often."""
    return np.random.default_rng(seed).integers(0, 256, (n, h, w, 3), dtype=np.uint8)


def smooth_frames(n: int, h: int, w: int) -> NDArray[np.uint8]:
    """Moving gradients with a little noise, like rendered camera frames."""
    yy, xx = np.mgrid[0:h, 0:w]
    noise = np.random.default_rng(0).integers(0, 4, (n, h, w, 3))
    ramps = np.stack([np.stack([xx * 2 + 3 * t, yy * 2 + 2 * t, xx + yy + t], axis=-1) for t in range(n)])
    frames: NDArray[np.uint8] = (np.abs((ramps % 400) - 200) + 20 + noise).clip(0, 255).astype(np.uint8)
    return frames


@pytest.mark.parametrize("h, w, seed", [(64, 80, 1), (64, 80, 2), (64, 80, 3), (64, 64, 1)])
def test_the_same_frames_give_the_same_bytes(tmp_path: Path, h: int, w: int, seed: int) -> None:
    # x264's MB-tree over B-frames read uninitialised stack memory, so its output followed whatever earlier
    # C calls had left there; the sort and hash between encodes leave different values each time. With
    # B-frames back on, a 64x80 case caught it about 1 time in 3.
    frames, churn = noise_frames(86, h, w, seed), np.random.default_rng(seed)
    hashes = set()
    for k in range(6):
        np.sort(churn.random(int(churn.integers(1_000, 50_000))))
        hashlib.sha256(churn.bytes(int(churn.integers(100, 10_000)))).digest()
        hashes.add(hashlib.sha256(video.encode(frames, tmp_path / f"{k}.mp4", 10.0).read_bytes()).hexdigest())
    assert len(hashes) == 1, f"{len(hashes)} different files from the same frames"


def test_decoded_frames_match_the_input(tmp_path: Path) -> None:
    frames = smooth_frames(30, 64, 96)
    decoded = video.decode(video.encode(frames, tmp_path / "v.mp4", 10.0))
    assert decoded.shape == frames.shape and decoded.dtype == np.uint8
    err = np.abs(decoded.astype(np.int16) - frames.astype(np.int16))
    assert err.mean() < 2.5 and np.percentile(err, 99) <= 8  # swscale + B-frames gave 1.73 and 5 here
    tail = video.decode(tmp_path / "v.mp4", 12, 20)  # a seek into the second GOP
    np.testing.assert_array_equal(tail, decoded[12:20])


def test_rgb_to_yuv420p_is_bt601_limited_range() -> None:
    rgb = np.array([[[0, 0, 0], [255, 255, 255]], [[255, 0, 0], [0, 0, 255]]], dtype=np.uint8)
    y, cb, cr = video.rgb_to_yuv420p(rgb)
    np.testing.assert_array_equal(y, [[16, 235], [81, 41]])  # black, white, red (81.48), blue (40.97)
    mean = rgb.reshape(-1, 3).mean(axis=0)  # chroma is the 2x2 block's mean colour's
    assert abs(int(cb[0, 0]) - (128 - 0.148223 * mean[0] - 0.290993 * mean[1] + 0.439216 * mean[2])) <= 0.5
    assert abs(int(cr[0, 0]) - (128 + 0.439216 * mean[0] - 0.367788 * mean[1] - 0.071427 * mean[2])) <= 0.5


def test_the_stream_is_what_info_json_says(tmp_path: Path) -> None:
    import av

    path = video.encode(smooth_frames(12, 32, 48), tmp_path / "v.mp4", 10.0)
    with av.open(str(path)) as container:
        ctx = container.streams.video[0].codec_context
        assert (ctx.name, ctx.pix_fmt, ctx.width, ctx.height) == ("h264", video.PIX_FMT, 48, 32)
    settings = re.search(rb"threads=(\d+) lookahead_threads=(\d+) sliced_threads=(\d+)", path.read_bytes())
    assert settings is not None and settings.groups() == (b"1", b"1", b"0")
    assert b" bframes=0 " in path.read_bytes()


def test_odd_sizes_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="even"):
        video.encode(np.zeros((2, 17, 32, 3), dtype=np.uint8), tmp_path / "v.mp4", 10.0)
