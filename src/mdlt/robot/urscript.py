"""URScript export: a program that moves the UR3 safely to the first pose, then plays the dance with servoj.

The program (docs/robot.md says how to run it, URSim first):

    def mdlt_dance():
      textmsg("mdlt: ...")
      movej([q0], a=<accel>, v=<speed>)      # the safe move to the first pose, at a low joint speed
      servoj([q_k], t=<dt>, lookahead_time=<lookahead>, gain=<gain>)   # one per frame, k = 0 .. N-1
      ...
      stopj(<accel>)
    end
    mdlt_dance()

Joint values are written with 17 significant digits, so they read back as exactly the floats of the
trajectory (and of the CSV beside it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mdlt.fileio import atomic_path


@dataclass(frozen=True)
class URScriptConfig:
    """servoj and safe-move settings; defaults match params.yaml `dance.urscript`."""

    lookahead_time: float = 0.1  # s, servoj smoothing horizon (UR range 0.03-0.2; longer = smoother, more lag)
    gain: float = 300.0  # servoj proportional gain (UR range 100-2000; lower = softer)
    move_speed: float = 0.25  # rad/s, joint speed of the initial movej to the first pose
    move_acceleration: float = 0.5  # rad/s², its joint acceleration (also the final stopj deceleration)

    def __post_init__(self) -> None:
        if not 0.03 <= self.lookahead_time <= 0.2:
            raise ValueError(
                f"dance.urscript.lookahead_time must be within 0.03-0.2 s (UR's range), got {self.lookahead_time}"
            )
        if not 100 <= self.gain <= 2000:
            raise ValueError(f"dance.urscript.gain must be within 100-2000 (UR's range), got {self.gain}")
        if not (0 < self.move_speed <= 1.0 and 0 < self.move_acceleration <= 2.0):
            raise ValueError(
                "dance.urscript: move_speed must be in (0, 1] rad/s and move_acceleration in (0, 2] rad/s²"
            )


def _pose(q: np.ndarray) -> str:
    return "[" + ", ".join(format(float(v), ".17g") for v in q) + "]"


def urscript_program(
    joints: np.ndarray, fps: float, config: URScriptConfig = URScriptConfig(), name: str = "mdlt_dance"
) -> str:
    """The URScript text for a (N, 6) joint trajectory (radians) sampled at `fps`."""
    joints = np.asarray(joints, np.float64)
    if joints.ndim != 2 or joints.shape[1] != 6 or not len(joints) or not np.isfinite(joints).all():
        raise ValueError(f"URScript: expected a finite (N>0, 6) joint trajectory, got {joints.shape}")
    dt = format(1.0 / fps, ".17g")
    servo = f", t={dt}, lookahead_time={config.lookahead_time:g}, gain={config.gain:g})"
    lines = [
        f"def {name}():",
        f'  textmsg("mdlt: {len(joints)} frames at {fps:g} fps ({len(joints) / fps:.1f} s)")',
        f"  movej({_pose(joints[0])}, a={config.move_acceleration:g}, v={config.move_speed:g})",
        *(f"  servoj({_pose(q)}{servo}" for q in joints),
        f"  stopj({config.move_acceleration:g})",
        "end",
        f"{name}()",
        "",
    ]
    return "\n".join(lines)


def write_urscript(joints: np.ndarray, fps: float, path: str | Path, config: URScriptConfig = URScriptConfig()) -> Path:
    """Write `urscript_program` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(urscript_program(joints, fps, config))
    return Path(path)
