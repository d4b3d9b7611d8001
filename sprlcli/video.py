"""Writing frames to a GIF or MP4 file with imageio (the ``video`` extra).

GIFs go through imageio's Pillow plugin, MP4s (H.264) through imageio-ffmpeg, which ships its
own ffmpeg binary. The file is written under a temporary name in the target folder and renamed
into place when the last frame is in, so an interrupted recording never leaves half a video
under the name asked for.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

import numpy as np

from sprlcli.atomic import AtomicPath
from sprlcli.errors import ConfigError

if TYPE_CHECKING:  # imageio is the optional video extra, imported on first use
    from imageio.core.format import Format

VIDEO_SUFFIXES = (".gif", ".mp4")
_INSTALL = "pip install 'sprl[video]' (imageio and imageio-ffmpeg)"


def check_video_path(path: Path) -> None:
    """A ConfigError unless ``path`` is a .gif / .mp4 in an existing folder and its writer is
    installed."""
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ConfigError(
            f"--video {path}: the file name must end in {' or '.join(VIDEO_SUFFIXES)}."
        )
    if not path.parent.is_dir():
        raise ConfigError(f"--video {path}: the folder {path.parent} does not exist.")
    modules = ["imageio"] + (["imageio_ffmpeg"] if suffix == ".mp4" else [])
    for module in modules:
        try:
            __import__(module)
        except ImportError:
            raise ConfigError(
                f"--video {path}: writing {suffix} files needs {module}: {_INSTALL}."
            ) from None


class VideoWriter:
    """``with VideoWriter(path, fps) as video: video.append(frame)`` for (H, W, 3) uint8 frames."""

    def __init__(self, path: Path, fps: float) -> None:
        check_video_path(path)
        self.path = Path(path)
        self.fps = float(fps)
        self.frames = 0
        # The suffix: imageio picks the format by the file name's extension.
        self._file = AtomicPath(self.path, suffix=self.path.suffix)
        self._tmp = self._file.tmp
        self._writer: Format.Writer | None = None

    def _open(self) -> Format.Writer:
        import imageio

        if self.path.suffix.lower() == ".gif":
            # Pillow's GIF duration is per frame, in milliseconds; loop=0 repeats forever.
            return imageio.get_writer(self._tmp, mode="I", duration=1000.0 / self.fps, loop=0)
        # libx264's yuv420p needs even sides; macro_block_size=2 pads nothing for even frames.
        return imageio.get_writer(self._tmp, fps=self.fps, macro_block_size=2)

    def append(self, frame: np.ndarray) -> None:
        if self._writer is None:
            self._writer = self._open()
        self._writer.append_data(np.asarray(frame, dtype=np.uint8))
        self.frames += 1

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            if self._writer is not None:
                self._writer.close()
            if exc_type is None and self.frames:
                self._file.commit()
        finally:
            self._file.discard()  # nothing left once committed
