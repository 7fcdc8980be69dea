"""MP4 videos of the simulated UR3 with the music: `mdlt dance --video` and the report's side-by-side."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mdlt.fileio import atomic_path
from mdlt.robot.ur3 import RobotConfig, Ur3


def write_video(
    panels: list[np.ndarray],
    fps: float,
    audio: str | Path,
    out: str | Path,
    video_fps: float,
    seconds: float | None = None,
    robot: RobotConfig = RobotConfig(),
    quality: int = 5,
    audio_rate: int | None = None,
    progress: bool = True,
) -> Path:
    """MP4 (H.264 + AAC) of the UR3 playing each of `panels` (joint angles (T, 4) or (T, 6) at `fps`)
    side by side, left to right, with the music of `audio`, headless.

    The first `seconds` (all of it when None, or the shortest panel if shorter) at `video_fps`: video
    frame j shows the trajectory frame nearest to time j / video_fps; the music is cut to the video.
    `quality` is imageio-ffmpeg's 1-10 (10 = best, largest) and `audio_rate` the AAC rate (None: the
    music's own). Written atomically.
    """
    import imageio_ffmpeg
    from tqdm import tqdm

    if not Path(audio).is_file():
        raise FileNotFoundError(f"{audio}: no such music file for the video")
    length = min(len(q) for q in panels)
    duration = length / fps if seconds is None else min(seconds, length / fps)
    n_frames = max(1, int(round(duration * video_fps)))
    index = np.minimum(np.round(np.arange(n_frames) * fps / video_fps).astype(int), length - 1)
    size = (robot.render.width * len(panels), robot.render.height)
    audio_options = ["-ar", str(audio_rate)] if audio_rate else []
    with atomic_path(out) as tmp, Ur3(robot) as ur3:
        writer = imageio_ffmpeg.write_frames(
            str(tmp),
            size,
            fps=video_fps,
            codec="libx264",
            quality=quality,
            macro_block_size=1,
            ffmpeg_log_level="error",
            audio_path=str(audio),
            audio_codec="aac",
            output_params=[*audio_options, "-shortest", "-f", "mp4"],
        )
        writer.send(None)
        try:  # one renderer, the panels' configurations in turn; each image is a fresh array
            streams = [ur3.frames(np.asarray(q)[index]) for q in panels]
            for images in tqdm(
                zip(*streams), total=n_frames, desc="rendering video", unit="frame", disable=not progress, leave=False
            ):
                writer.send(np.ascontiguousarray(np.concatenate(images, axis=1)))
        finally:
            writer.close()
    return Path(out)
