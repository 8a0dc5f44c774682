"""The MuJoCo scene of a task, posed kinematically from a symbolic state and rendered.

Table, board with a dark slot under every piece, the pieces, and a gripper at
the right that shows the piece in hand. Nothing is simulated: each state sets
the piece bodies' poses and MuJoCo only computes kinematics and draws. Shadows
are off (with Mesa's software EGL they cost ~50x the rest of a frame), and so
are multisampling and the tiled ground plane, which cost another ~5x.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import mujoco  # noqa: E402  (MUJOCO_GL must be set before the import)
import numpy as np  # noqa: E402

from vgmr.env import layout as L  # noqa: E402
from vgmr.env.rules import State  # noqa: E402
from vgmr.env.task import Piece, Task  # noqa: E402

RGB = {
    "red": (0.85, 0.1, 0.1), "orange": (1.0, 0.55, 0.0), "yellow": (0.95, 0.9, 0.1),
    "green": (0.1, 0.7, 0.2), "cyan": (0.0, 0.85, 0.9), "blue": (0.1, 0.25, 0.95),
    "purple": (0.55, 0.15, 0.75), "pink": (1.0, 0.55, 0.8), "brown": (0.55, 0.33, 0.12),
    "white": (0.97, 0.97, 0.97),
}
BOARD_Y = 0.10
BOARD_TOP = 0.02
SLOT_COLUMNS = (-0.14, 0.14)
SLOT_ROWS = (-0.1, -0.157, -0.214, -0.271)
"""table places, two columns of four in front of the board; pieces lie along x there"""
HAND = (0.235, 0.10, 0.10)
"""centre of the piece in hand, right of the board, held along y"""
CAMERAS = {
    # name: (position, target, vertical field of view in degrees)
    "scene": ((0.0, -0.15, 0.95), (0.0, -0.015, 0.0), 37),
    # The goal image shows only the board, twice as large, so that the stacking
    # order where beams cross (what choosing the next piece needs) stays legible.
    "board": ((0.0, BOARD_Y - 0.06, 0.62), (0.0, BOARD_Y + 0.01, BOARD_TOP), 36),
}
_YAW_90 = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
_ROLL_90 = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])
_PITCH_90 = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def _nail_shaft(piece: Piece) -> float:
    return max(piece.pose.z, L.BEAM_THICKNESS)


def _geoms(piece: Piece) -> str:
    """The piece's geoms in its body frame (beam: long axis x; nail, peg: axis z)."""
    rgba = " ".join(f"{v:.3f}" for v in RGB[piece.color]) + " 1"
    if piece.kind == "beam":
        size = f"{piece.pose.length / 2} {L.BEAM_WIDTH / 2} {L.BEAM_THICKNESS / 2}"
        return f'<geom type="box" size="{size}" rgba="{rgba}"/>'
    if piece.kind == "nail":
        shaft = _nail_shaft(piece)
        head_z = shaft / 2 + L.NAIL_HEAD_HEIGHT / 2
        return (
            f'<geom type="cylinder" size="{L.NAIL_RADIUS} {shaft / 2}" rgba="{rgba}"/>'
            f'<geom type="cylinder" size="{L.NAIL_HEAD_RADIUS} {L.NAIL_HEAD_HEIGHT / 2}" '
            f'pos="0 0 {head_z}" rgba="{rgba}"/>'
        )
    return f'<geom type="cylinder" size="{L.PEG_RADIUS} {L.PEG_HEIGHT / 2}" rgba="{rgba}"/>'


def _slot(piece: Piece) -> str:
    x0, x1, y0, y1 = piece.pose.footprint(piece.kind)
    pad = 0.003
    size = f"{(x1 - x0) / 2 + pad} {(y1 - y0) / 2 + pad} 0.0005"
    pos = f"{(x0 + x1) / 2} {BOARD_Y + (y0 + y1) / 2} {BOARD_TOP + 0.0005}"
    return f'<geom type="box" size="{size}" pos="{pos}" rgba="0.06 0.06 0.07 1"/>'


def _camera(name: str, position, target, fovy: float) -> str:
    """A camera at `position` looking at `target`, image x along world x."""
    forward = np.subtract(target, position)
    z_axis = -forward / np.linalg.norm(forward)  # MuJoCo cameras look along their -z
    y_axis = np.cross(z_axis, [1.0, 0.0, 0.0])
    xyaxes = " ".join(f"{v:.5f}" for v in [1.0, 0.0, 0.0, *y_axis])
    return f'<camera name="{name}" pos="{" ".join(map(str, position))}" xyaxes="{xyaxes}" fovy="{fovy}"/>'


def scene_xml(task: Task) -> str:
    """MJCF of the task's scene (pieces start at the origin; `Scene.pose` moves them)."""
    cameras = "".join(_camera(name, *view) for name, view in CAMERAS.items())
    hx, hy, hz = HAND
    bodies = "".join(f'<body name="{p.color}">{_geoms(p)}</body>' for p in task.pieces)
    return f"""
<mujoco model="board_assembly">
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
  </visual>
  <worldbody>
    <light directional="true" dir="0.2 0.4 -1" diffuse="0.5 0.5 0.5" castshadow="false"/>
    <geom type="box" size="0.6 0.6 0.01" pos="0 0 -0.01" rgba="0.5 0.5 0.52 1"/>
    <geom type="box" size="{L.BOARD_HALF} {L.BOARD_HALF} {BOARD_TOP / 2}" pos="0 {BOARD_Y} {BOARD_TOP / 2}"
          rgba="0.22 0.24 0.28 1"/>
    {"".join(_slot(p) for p in task.pieces)}
    <geom type="box" size="0.033 0.012 0.006" pos="{hx} {hy} {hz + 0.05}" rgba="0.12 0.12 0.12 1"/>
    <geom type="box" size="0.004 0.012 0.03" pos="{hx - 0.03} {hy} {hz + 0.02}" rgba="0.12 0.12 0.12 1"/>
    <geom type="box" size="0.004 0.012 0.03" pos="{hx + 0.03} {hy} {hz + 0.02}" rgba="0.12 0.12 0.12 1"/>
    {cameras}
    {bodies}
  </worldbody>
</mujoco>"""


def piece_pose(task: Task, piece: Piece, state: State) -> tuple[np.ndarray, np.ndarray]:
    """World position and quaternion (w, x, y, z) of `piece`'s body in `state`."""
    placement = state.placement(piece.color)
    if placement == "inserted":
        pose = piece.pose
        quat = _YAW_90 if piece.kind == "beam" and pose.axis == "y" else _IDENTITY
        if piece.kind == "beam":
            z = pose.z + L.BEAM_THICKNESS / 2
        elif piece.kind == "nail":
            z = _nail_shaft(piece) / 2
        else:
            z = 0.0  # a peg sits half sunk in its hole
        return np.array([pose.x, BOARD_Y + pose.y, BOARD_TOP + z]), quat
    lying = placement == "lying"
    # Off the board every piece lies along x: beams flat (upright) or on their side
    # (lying); nails and pegs standing (upright) or on their side, axis along x.
    if piece.kind == "beam":
        quat = _ROLL_90 if lying else _IDENTITY
        half_height = (L.BEAM_WIDTH if lying else L.BEAM_THICKNESS) / 2
    else:
        quat = _PITCH_90 if lying else _IDENTITY
        radius, half_length = (
            (L.NAIL_HEAD_RADIUS, _nail_shaft(piece) / 2) if piece.kind == "nail" else (L.PEG_RADIUS, L.PEG_HEIGHT / 2)
        )
        half_height = radius if lying else half_length
    if state.held == piece.color:
        return np.array(HAND), _mul(_YAW_90, quat)
    slot = task.table_slots.index(piece.color)
    x = SLOT_COLUMNS[slot // len(SLOT_ROWS)]
    return np.array([x, SLOT_ROWS[slot % len(SLOT_ROWS)], half_height]), quat


class Scene:
    """A task's MuJoCo model and an offscreen renderer of its states."""

    def __init__(self, task: Task, image_size: int):
        self.task = task
        self.model = mujoco.MjModel.from_xml_string(scene_xml(task))
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, image_size, image_size)
        self._body = {p.color: self.model.body(p.color).id for p in task.pieces}

    def render(self, state: State, camera: str = "scene") -> np.ndarray:
        """RGB image (H, W, 3) uint8 of `state` seen from `camera` ("scene" or "board")."""
        for piece in self.task.pieces:
            pos, quat = piece_pose(self.task, piece, state)
            body = self._body[piece.color]
            self.model.body_pos[body] = pos
            self.model.body_quat[body] = quat
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)  # the camera pose lives in data too
        self.renderer.update_scene(self.data, camera=camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()
