"""URScript export: well formed, the safe move first, one servoj per frame with the trajectory's values."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mdlt.robot.urscript import URScriptConfig, urscript_program, write_urscript

NUMBER = r"-?\d+(?:\.\d+)?(?:e-?\d+)?"
POSE = rf"\[({NUMBER}(?:, {NUMBER}){{5}})\]"


def parse_program(text: str) -> dict:
    """The program's parts, checked against the exact layout urscript_program promises."""
    lines = text.splitlines()
    assert lines[0] == "def mdlt_dance():" and lines[-2:] == ["end", "mdlt_dance()"]
    body = lines[1:-2]
    assert body[0].startswith('  textmsg("') and re.fullmatch(r"  stopj\(" + NUMBER + r"\)", body[-1])
    move = re.fullmatch(rf"  movej\({POSE}, a=({NUMBER}), v=({NUMBER})\)", body[1])
    assert move, body[1]
    servos = [
        re.fullmatch(rf"  servoj\({POSE}, t=({NUMBER}), lookahead_time=({NUMBER}), gain=({NUMBER})\)", line)
        for line in body[2:-1]
    ]
    assert all(servos), [line for line, m in zip(body[2:-1], servos) if not m][:2]
    return {
        "movej": np.array(move.group(1).split(", "), float),
        "a": float(move.group(2)),
        "v": float(move.group(3)),
        "servoj": np.array([m.group(1).split(", ") for m in servos], float),
        "t": np.array([float(m.group(2)) for m in servos]),
        "lookahead": {float(m.group(3)) for m in servos},
        "gain": {float(m.group(4)) for m in servos},
    }


def test_program_plays_every_frame_after_a_slow_move_to_the_first(tmp_path) -> None:
    rng = np.random.default_rng(0)
    joints = np.cumsum(rng.normal(0, 0.01, (123, 6)), axis=0)
    config = URScriptConfig(lookahead_time=0.05, gain=500, move_speed=0.2, move_acceleration=0.4)
    path = write_urscript(joints, 60.0, tmp_path / "dance.script", config)
    program = parse_program(path.read_text())
    np.testing.assert_array_equal(program["servoj"], joints)  # 17 digits: the same floats
    np.testing.assert_array_equal(program["movej"], joints[0])
    assert (program["a"], program["v"]) == (0.4, 0.2)
    np.testing.assert_allclose(program["t"], 1 / 60, rtol=1e-15)
    assert program["lookahead"] == {0.05} and program["gain"] == {500.0}


def test_bad_trajectory_or_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        urscript_program(np.full((3, 6), np.nan), 60.0)
    with pytest.raises(ValueError, match="N>0, 6"):
        urscript_program(np.zeros((3, 4)), 60.0)
    with pytest.raises(ValueError, match="gain"):
        URScriptConfig(gain=5000)
    with pytest.raises(ValueError, match="lookahead_time"):
        URScriptConfig(lookahead_time=1.0)
