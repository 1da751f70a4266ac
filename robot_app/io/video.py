"""Video files: H.264 (yuv420p, faststart) MP4 through PyAV, written atomically, and a reader.

Browsers play H.264 in yuv420p with the ``moov`` atom at the front (``faststart``); OpenCV's
wheels cannot write H.264, so frames go through PyAV's libx264 encoder.
"""

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from robot_app.errors import file_error
from robot_app.io.atomic import temporary_sibling

CODEC = "libx264"
PIX_FMT = "yuv420p"
CRF = "23"  # x264 constant rate factor: visually clean for rendered scenes at ~1 Mbit/s
PRESET = "veryfast"  # x264 speed/size trade-off; the renderer, not the encoder, is the bottleneck


def rgb_to_yuv420p(rgb: np.ndarray) -> np.ndarray:
    """RGB (H, W, 3) uint8 -> planar yuv420p (H * 3 / 2, W) uint8 (BT.601, what the encoder takes).

    OpenCV's conversion costs ~1 ms at 1280 x 720, a fifth of the encoder's own; done in the
    render workers, it also halves the bytes they send.
    """
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2YUV_I420)


class H264Writer:
    """Write RGB frames (H, W, 3) uint8 into an MP4; the file appears only when closed cleanly.

    Parameters
    ----------
    path : path
        ``.mp4`` to write (replaced atomically on `close`).
    width, height : int
        Frame size, px (even numbers, as yuv420p needs).
    fps : int
        Frames per second.

    Examples
    --------
    >>> with H264Writer("out.mp4", 640, 480, 30) as w:  # doctest: +SKIP
    ...     w.write(frame)
    """

    def __init__(self, path, width: int, height: int, fps: int = 30):
        import av

        if width % 2 or height % 2:
            raise ValueError(f"yuv420p needs an even frame size, got {width}x{height}")
        self.path = Path(path)
        fd, self._tmp = temporary_sibling(self.path, suffix=".mp4")
        os.close(fd)
        try:
            self._container = av.open(self._tmp, mode="w", format="mp4", container_options={"movflags": "+faststart"})
            self._stream = self._container.add_stream(CODEC, rate=Fraction(int(fps), 1))
            self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, PIX_FMT
            self._stream.options = {"crf": CRF, "preset": PRESET}
        except BaseException:
            os.unlink(self._tmp)
            raise
        self.frames = 0
        self._av = av

    def write(self, image: np.ndarray) -> None:
        """Append one frame: RGB (H, W, 3) uint8, or planar yuv420p (H * 3 / 2, W) uint8 (`rgb_to_yuv420p`)."""
        fmt = "rgb24" if image.ndim == 3 else "yuv420p"
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format=fmt)
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and move the finished file into place."""
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Drop the partial file."""
        try:
            self._container.close()
        finally:
            if os.path.exists(self._tmp):
                os.unlink(self._tmp)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()


# ----- frame timing (pure numpy: the report's chapters use it without the renderer) ------------
def frame_ticks(t_s, fps: float, t_from: float = None, t_to: float = None) -> np.ndarray:
    """Log tick shown at each frame time ``t_from + f / fps`` up to `t_to` (nearest earlier tick).

    Frame ``f`` is displayed from ``f / fps`` to ``(f + 1) / fps`` video time.
    """
    t_s = np.asarray(t_s)
    t_from = t_s[0] if t_from is None else t_from
    t_to = t_s[-1] if t_to is None else t_to
    times = t_from + np.arange(int(np.floor((t_to - t_from) * fps + 1e-9)) + 1) / fps
    return np.clip(np.searchsorted(t_s, times + 1e-9, side="right") - 1, 0, len(t_s) - 1)


def first_frames(start_of_tick, ticks) -> np.ndarray:
    """First frame (S,) showing each start, from the start index per log tick (T,) and the ticks per frame (F,).

    Starts run in index order; a start too short for any frame gets the next start's first frame.
    """
    shown = np.asarray(start_of_tick)[np.asarray(ticks)]
    n = int(np.max(start_of_tick)) + 1 if len(start_of_tick) else 0
    return np.array([int(np.argmax(shown >= i)) if np.any(shown >= i) else len(shown) for i in range(n)], dtype=int)


def seek_time_s(frame: int, fps: float) -> float:
    """Video time that shows `frame` in any player: the middle of its display interval, s."""
    return (frame + 0.5) / fps


def probe(path) -> dict:
    """Codec name, pixel format, size, frame rate and decoded frame count of a video file."""
    import av

    path = Path(path)
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            info = {"codec": stream.codec_context.name, "pix_fmt": stream.codec_context.pix_fmt,
                    "width": stream.codec_context.width, "height": stream.codec_context.height,
                    "fps": float(stream.average_rate) if stream.average_rate else float("nan")}
            info["frames"] = sum(1 for _ in container.decode(stream))
    except (av.error.FFmpegError, IndexError) as e:
        raise file_error(path, f"not a readable video ({e})")
    return info


def read_frames(path, indices=None) -> list:
    """Decoded RGB frames (H, W, 3) uint8 of a video; all, or those at the given indices."""
    import av

    wanted = None if indices is None else set(int(i) for i in indices)
    out = []
    with av.open(str(path)) as container:
        for i, frame in enumerate(container.decode(video=0)):
            if wanted is None or i in wanted:
                out.append(frame.to_ndarray(format="rgb24"))
    return out


def moov_before_mdat(path) -> bool:
    """Whether the MP4's index (``moov``) precedes its media data (``mdat``): faststart."""
    data = Path(path).read_bytes()
    pos, order = 0, []
    while pos + 8 <= len(data):
        size = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8].decode("latin-1")
        if size == 1:
            size = int.from_bytes(data[pos + 8:pos + 16], "big")
        order.append(kind)
        if size < 8:
            break
        pos += size
    return "moov" in order and "mdat" in order and order.index("moov") < order.index("mdat")
