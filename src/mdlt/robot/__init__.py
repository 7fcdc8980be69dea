"""The UR3 robot: MuJoCo model, DH kinematics, headless rendering and playback (`mdlt.robot.ur3`).

MuJoCo picks its OpenGL back end (MUJOCO_GL) when it is first imported; headless rendering needs
`egl` or `osmesa`, which the `mdlt` command sets by default (`mdlt.workers.configure_process`).
"""

from mdlt.robot.ur3 import JOINT_NAMES, RenderConfig, RobotConfig, Ur3, dh_forward

__all__ = ["JOINT_NAMES", "RenderConfig", "RobotConfig", "Ur3", "dh_forward"]
