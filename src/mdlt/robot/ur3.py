"""The UR3 arm: standard DH kinematics, the MuJoCo model written from them, rendering and playback.

`ur3.xml` beside this file is the MuJoCo model `mdlt.robot.mjcf` writes from the DH parameters
here; `Ur3` loads it and sets the limits and camera of its `RobotConfig`.
Rendering is headless: an offscreen OpenGL context of the back end MUJOCO_GL names (`egl` by default).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

UR3_XML = Path(__file__).with_name("ur3.xml")
JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
# UR3 standard DH parameters (metres, radians), SPEC §4.3.
DH_D = (0.1519, 0.0, 0.0, 0.11235, 0.08535, 0.0819)
DH_A = (0.0, -0.24365, -0.21325, 0.0, 0.0, 0.0)
DH_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
MAX_RENDER_SIZE = (1920, 1080)  # offscreen framebuffer (width, height)


@dataclass(frozen=True)
class RenderConfig:
    """Image size and the camera (as MuJoCo's free camera); defaults match params.yaml `robot.render`."""

    width: int = 480
    height: int = 480
    lookat: tuple[float, float, float] = (0.0, 0.0, 0.15)  # metres, robot base frame (the shoulder)
    distance: float = 1.6  # metres from lookat
    azimuth: float = 90.0  # degrees; 90: looking along +y0, i.e. at the dancer's front
    elevation: float = -12.0  # degrees; negative: from above


@dataclass(frozen=True)
class RobotConfig:
    """UR3 limits, fixed wrist values and rendering; defaults match params.yaml `robot:`."""

    position_limits_deg: tuple[float, ...] = (360.0, 360.0, 180.0, 360.0, 360.0, 360.0)  # ± per joint
    velocity_limits_deg_s: tuple[float, ...] = (180.0, 180.0, 180.0, 360.0, 360.0, 360.0)
    acceleration_limits_deg_s2: tuple[float, ...] = (1150.0, 1190.0, 1990.0, 1990.0, 1990.0, 1990.0)
    wrist_2: float = 0.0  # rad, held while q1..q4 drive the first four joints
    wrist_3: float = 0.0  # rad
    render: RenderConfig = field(default_factory=RenderConfig)

    def __post_init__(self) -> None:
        for name in ("position_limits_deg", "velocity_limits_deg_s", "acceleration_limits_deg_s2"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 6 or min(value) <= 0:
                raise ValueError(f"robot.{name} must be 6 positive numbers, got {list(value)}")
            object.__setattr__(self, name, value)
        width, height = self.render.width, self.render.height
        if not (0 < width <= MAX_RENDER_SIZE[0] and 0 < height <= MAX_RENDER_SIZE[1]):
            raise ValueError(f"robot.render size {width}x{height} must be within {MAX_RENDER_SIZE}")

    @property
    def position_limits(self) -> np.ndarray:
        """± position limit per joint, radians (6,)."""
        return np.radians(self.position_limits_deg)

    @property
    def velocity_limits(self) -> np.ndarray:
        """Velocity limit per joint, rad/s (6,)."""
        return np.radians(self.velocity_limits_deg_s)

    @property
    def acceleration_limits(self) -> np.ndarray:
        """Acceleration limit per joint, rad/s² (6,)."""
        return np.radians(self.acceleration_limits_deg_s2)


# --- DH kinematics in numpy --------------------------------------------------------------------


def dh_forward(q: np.ndarray) -> np.ndarray:
    """Link frames T_01..T_06 (N, 6, 4, 4) of joint configurations q (N, 6), standard DH products."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 6:
        raise ValueError(f"q must be (N, 6), got {q.shape}")
    n = len(q)
    frames = np.empty((n, 6, 4, 4))
    current = np.broadcast_to(np.eye(4), (n, 4, 4))
    for i in range(6):
        c, s = np.cos(q[:, i]), np.sin(q[:, i])
        ca, sa = np.cos(DH_ALPHA[i]), np.sin(DH_ALPHA[i])
        step = np.zeros((n, 4, 4))  # Rz(θ) Tz(d) Tx(a) Rx(α)
        step[:, 0] = np.stack([c, -s * ca, s * sa, DH_A[i] * c], axis=1)
        step[:, 1] = np.stack([s, c * ca, -c * sa, DH_A[i] * s], axis=1)
        step[:, 2, 1:] = (sa, ca, DH_D[i])
        step[:, 3, 3] = 1.0
        current = current @ step
        frames[:, i] = current
    return frames


# --- The camera ---------------------------------------------------------------------------------


def camera_pose(render: RenderConfig) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and rotation matrix (3, 3) of the camera MuJoCo's free camera would have."""
    az, el = np.radians(render.azimuth), np.radians(render.elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.asarray(render.lookat) - render.distance * forward, np.stack([right, up, -forward], axis=1)


# --- The model in MuJoCo ------------------------------------------------------------------------


class Ur3:
    """The UR3 model: configurations, MuJoCo kinematics, rendering and playback through its actuators.

    Arm angles (N, 4) are completed with the fixed wrist_2/wrist_3 of the config; (N, 6) are used as
    they are. Use as a context manager (or call `close`) to free the renderer.
    """

    def __init__(self, config: RobotConfig = RobotConfig()) -> None:
        self.config = config
        self.model = mujoco.MjModel.from_xml_path(str(UR3_XML))
        limits = config.position_limits  # the params' limits, should they differ from the file's
        self.model.jnt_range[:] = np.stack([-limits, limits], axis=1)
        self.model.actuator_ctrlrange[:] = self.model.jnt_range
        cam_pos, cam_rot = camera_pose(config.render)
        self.model.cam_pos[0] = cam_pos
        mujoco.mju_mat2Quat(self.model.cam_quat[0], cam_rot.ravel())
        self.data = mujoco.MjData(self.model)
        self._sites = [self.model.site(f"frame{i + 1}").id for i in range(6)]
        self._renderer: _Offscreen | None = None

    def __enter__(self) -> Ur3:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def configurations(self, q: np.ndarray) -> np.ndarray:
        """Joint configurations (N, 6) from arm angles q1..q4 (N, 4) or full configurations (N, 6)."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        if q.shape[1] == 4:
            wrists = np.broadcast_to([self.config.wrist_2, self.config.wrist_3], (len(q), 2))
            return np.hstack([q, wrists])
        if q.shape[1] != 6:
            raise ValueError(f"joint angles must be (N, 4) or (N, 6), got {q.shape}")
        return q

    def set(self, q: np.ndarray) -> None:
        """Put the model in one configuration ((4,) or (6,)) and update its kinematics."""
        self.data.qpos[:] = self.configurations(q)[0]
        self.data.qvel[:] = 0.0
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)  # cameras and lights follow the bodies

    def link_frames(self, q: np.ndarray) -> np.ndarray:
        """MuJoCo's frames of DH frames 1..6 (N, 6, 4, 4) for configurations q (N, 4 or 6)."""
        configs = self.configurations(q)
        frames = np.zeros((len(configs), 6, 4, 4))
        frames[:, :, 3, 3] = 1.0
        for k, config in enumerate(configs):
            self.set(config)
            frames[k, :, :3, 3] = self.data.site_xpos[self._sites]
            frames[k, :, :3, :3] = self.data.site_xmat[self._sites].reshape(6, 3, 3)
        return frames

    def end_effector(self, q: np.ndarray) -> np.ndarray:
        """Flange positions (N, 3) in the base frame."""
        return self.link_frames(q)[:, 5, :3, 3]

    def frames(
        self, q: np.ndarray, segments: list[np.ndarray] | None = None, robot_alpha: float = 1.0
    ) -> Iterator[np.ndarray]:
        """RGB images (H, W, 3) uint8 of configurations q, one at a time (for long videos).

        `segments`, if given, is one (K, 2, 3) array per frame of line segments (base frame, metres)
        drawn as thin red capsules, e.g. the human arm being imitated; `robot_alpha` < 1 makes the
        robot translucent so that segments inside it show.
        """
        configs = self.configurations(q)
        if segments is not None and len(segments) != len(configs):
            raise ValueError(f"{len(segments)} segment sets for {len(configs)} frames")
        if self._renderer is None:
            self._renderer = _Offscreen(self.model, self.config.render.width, self.config.render.height)
        for k, config in enumerate(configs):
            self.set(config)
            scene = self._renderer.update(self.data)
            for geom in scene.geoms[: scene.ngeom]:
                geom.rgba[3] *= robot_alpha
            if segments is not None:
                _add_segments(scene, segments[k])
            yield self._renderer.read()

    def render(self, q: np.ndarray, segments: list[np.ndarray] | None = None, robot_alpha: float = 1.0) -> np.ndarray:
        """RGB images (N, H, W, 3) uint8 of configurations q from the `front` camera (see `frames`)."""
        return np.stack(list(self.frames(q, segments, robot_alpha)))

    def play(self, q: np.ndarray, fps: float) -> np.ndarray:
        """Play a trajectory (N, 4 or 6) at `fps` through the position actuators; tracked qpos (N, 6).

        Starts at rest on the first configuration; the actuator targets follow the trajectory
        linearly between frames, and the joint positions are read at each frame time.
        """
        targets = self.configurations(q)
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        times = np.arange(len(targets)) / fps
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = targets[0]
        tracked = np.empty_like(targets)
        tracked[0] = targets[0]
        dt = self.model.opt.timestep
        for k in range(1, len(targets)):
            while self.data.time < times[k] - 0.5 * dt:
                t = self.data.time + dt  # target at the end of the step
                w = np.clip((t - times[k - 1]) * fps, 0.0, 1.0)
                self.data.ctrl[:] = (1 - w) * targets[k - 1] + w * targets[k]
                mujoco.mj_step(self.model, self.data)
            tracked[k] = self.data.qpos
        return tracked


class _Offscreen:
    """An offscreen OpenGL context and scene that render the model's `front` camera.

    `mujoco.Renderer` fixes its OpenGL back end when mujoco is first imported, so it falls back to
    GLFW (which needs a display) if anything imported mujoco before MUJOCO_GL was set; choosing the
    back end here keeps rendering headless whatever the import order.
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        backend = os.environ.get("MUJOCO_GL", "").strip().lower() or "egl"
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        elif backend == "glfw":
            from mujoco.glfw import GLContext
        else:
            raise ValueError(f"MUJOCO_GL={backend!r}: expected egl (headless), osmesa (software) or glfw")
        self.model, self.width, self.height = model, width, height
        self.gl = GLContext(width, height)
        self.gl.make_current()
        self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.scene = mujoco.MjvScene(model, maxgeom=1000)
        self.option, self.perturb = mujoco.MjvOption(), mujoco.MjvPerturb()
        self.camera = mujoco.MjvCamera()
        self.camera.type, self.camera.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, model.camera("front").id
        self.rect = mujoco.MjrRect(0, 0, width, height)

    def update(self, data: mujoco.MjData) -> mujoco.MjvScene:
        mujoco.mjv_updateScene(
            self.model, data, self.option, self.perturb, self.camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene
        )
        return self.scene

    def read(self) -> np.ndarray:
        self.gl.make_current()
        mujoco.mjr_render(self.rect, self.scene, self.context)
        pixels = np.empty((self.height, self.width, 3), np.uint8)
        mujoco.mjr_readPixels(pixels, None, self.rect, self.context)
        return pixels[::-1]  # OpenGL's rows run bottom-up

    def close(self) -> None:
        self.context.free()
        self.gl.free()


def _add_segments(scene: mujoco.MjvScene, segments: np.ndarray) -> None:
    for start, end in np.asarray(segments, dtype=np.float64):
        if scene.ngeom >= scene.maxgeom:
            return
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(
            geom,
            mujoco.mjtGeom.mjGEOM_CAPSULE,
            np.zeros(3),
            np.zeros(3),
            np.eye(3).ravel(),
            np.array([0.9, 0.15, 0.1, 0.85], dtype=np.float32),
        )
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.015, start, end)
        scene.ngeom += 1
