"""Board geometry: where pieces sit when assembled, and dependencies from real overlap.

Coordinates are metres in the board frame (origin at the board centre, z up from
the board's top face). Beams lie along x or y in lanes; a beam crossing an
earlier one rests on it, one thickness higher, and must go in after it. A nail
pins every beam that covers its point and goes in after all of them. Pegs sit
in free spots and depend on nothing.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

BOARD_HALF = 0.16
"""half side of the square board"""
BEAM_WIDTH = 0.045
BEAM_THICKNESS = 0.015
BEAM_LENGTHS = (0.14, 0.2, 0.26)
LANES = (-0.1, -0.05, 0.0, 0.05, 0.1)
"""offsets of the beam lanes; 0.05 apart so parallel beams never touch"""
NAIL_RADIUS = 0.007
NAIL_HEAD_RADIUS = 0.016
NAIL_HEAD_HEIGHT = 0.008
PEG_RADIUS = 0.015
PEG_HEIGHT = 0.035
PEG_SPOTS = ((-0.14, -0.14), (-0.14, 0.14), (0.14, -0.14), (0.14, 0.14))


@dataclass(frozen=True)
class Pose:
    """Assembled pose: centre (x, y), bottom height z; beams add their axis and length."""

    x: float
    y: float
    z: float = 0.0
    axis: str = "x"
    length: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Pose:
        pose = cls(**{k: (str(v) if k == "axis" else float(v)) for k, v in data.items()})
        if pose.axis not in ("x", "y"):
            raise ValueError(f"axis={pose.axis!r}; allowed: 'x', 'y'")
        return pose

    def footprint(self, kind: str) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the piece seen from above."""
        if kind == "beam":
            half_x, half_y = ((self.length / 2, BEAM_WIDTH / 2) if self.axis == "x"
                              else (BEAM_WIDTH / 2, self.length / 2))
        else:
            half_x = half_y = NAIL_HEAD_RADIUS if kind == "nail" else PEG_RADIUS
        return (self.x - half_x, self.x + half_x, self.y - half_y, self.y + half_y)

    def top(self, kind: str) -> float:
        """Height of the piece's top face above the board when assembled."""
        if kind == "beam":
            return self.z + BEAM_THICKNESS
        return self.z + (NAIL_HEAD_HEIGHT if kind == "nail" else PEG_HEIGHT / 2)


def _overlap(a: tuple, b: tuple) -> bool:
    return min(a[1], b[1]) - max(a[0], b[0]) > 1e-9 and min(a[3], b[3]) - max(a[2], b[2]) > 1e-9


def _covers(box: tuple, x: float, y: float) -> bool:
    return box[0] < x < box[1] and box[2] < y < box[3]


def generate_board(rng: np.random.Generator, colors: list[str]):
    """Kinds, assembled poses and (before, after) dependencies for `colors`."""
    n = len(colors)
    n_nails = int(rng.integers(0, min(2, n - 2) + 1)) if n >= 3 else 0
    n_pegs = int(rng.random() < 0.3) if n - n_nails >= 3 else 0
    n_beams = n - n_nails - n_pegs
    kinds = ["beam"] * n_beams + ["nail"] * n_nails + ["peg"] * n_pegs
    beams = _place_beams(rng, n_beams)
    nails = _place_nails(rng, beams, n_nails)
    pegs = _place_pegs(rng, n_pegs)
    poses = beams + nails + pegs
    order = rng.permutation(n)  # colours are assigned independently of the kinds
    kinds = [kinds[i] for i in order]
    poses = [poses[i] for i in order]
    return kinds, poses, dependencies_from_geometry(kinds, poses, colors)


def _place_beams(rng: np.random.Generator, n_beams: int) -> list[Pose]:
    """Beams in free lanes; each rests one thickness above the highest beam it crosses."""
    beams: list[Pose] = []
    free = [(axis, lane) for axis in "xy" for lane in LANES]
    for _ in range(n_beams):
        axis, lane = free.pop(int(rng.integers(len(free))))
        length = float(rng.choice(BEAM_LENGTHS))
        slack = BOARD_HALF - 0.01 - length / 2
        along = float(np.round(rng.uniform(-slack, slack), 3))
        x, y = (along, lane) if axis == "x" else (lane, along)
        candidate = Pose(x, y, 0.0, axis, length)
        below = [b.top("beam") for b in beams if _overlap(b.footprint("beam"), candidate.footprint("beam"))]
        beams.append(Pose(x, y, max(below, default=0.0), axis, length))
    return beams


def _place_nails(rng: np.random.Generator, beams: list[Pose], n_nails: int) -> list[Pose]:
    """Nails at lane crossings where possible (pinning two beams), else along a beam."""
    spots = []
    for beam in beams:
        for lane in LANES:
            x, y = (lane, beam.y) if beam.axis == "x" else (beam.x, lane)
            if _covers(beam.footprint("beam"), x, y):
                spots.append((x, y))
    # Prefer spots that pin the most beams: those make the nail wait for several pieces.
    spots = sorted(set(spots), key=lambda p: (-sum(_covers(b.footprint("beam"), *p) for b in beams), p))
    shortlist = spots[: 2 * n_nails]
    nails: list[Pose] = []
    for k in rng.choice(len(shortlist), size=n_nails, replace=False):
        x, y = shortlist[int(k)]
        top = max(b.top("beam") for b in beams if _covers(b.footprint("beam"), x, y))
        nails.append(Pose(x, y, top))
    return nails


def _place_pegs(rng: np.random.Generator, n_pegs: int) -> list[Pose]:
    """Pegs in board corners, which no lane reaches, so they depend on nothing."""
    picks = rng.choice(len(PEG_SPOTS), size=n_pegs, replace=False)
    return [Pose(*PEG_SPOTS[int(i)]) for i in picks]


def dependencies_from_geometry(kinds: list[str], poses: list[Pose], colors: list[str]) -> list[tuple[str, str]]:
    """(before, after) for each pair where `after` rests on or pins through `before`."""
    edges = []
    for i, (kind_i, pose_i) in enumerate(zip(kinds, poses)):
        for j, (kind_j, pose_j) in enumerate(zip(kinds, poses)):
            if kind_i != "beam" or i == j:
                continue
            box_i = pose_i.footprint("beam")
            if kind_j == "beam" and pose_j.z > pose_i.z and _overlap(box_i, pose_j.footprint("beam")):
                edges.append((colors[i], colors[j]))
            elif kind_j == "nail" and _covers(box_i, pose_j.x, pose_j.y):
                edges.append((colors[i], colors[j]))
    return edges


def default_poses(kinds: list[str], colors: list[str], dependencies: list[tuple[str, str]]) -> list[Pose]:
    """A layout for a hand-written task without poses: stacked by depth in the DAG.

    Beams alternate axis with their depth and sit at that depth's height; nails
    and pegs go on a row of free spots. It is only for rendering: the rules
    follow the given dependencies.
    """
    depth = {c: 0 for c in colors}
    for _ in colors:  # longest-path depth by relaxation; the DAG has at most len(colors) levels
        for before, after in dependencies:
            depth[after] = max(depth[after], depth[before] + 1)
    poses, lane_use = [], {"x": 0, "y": 0}
    small = iter(np.round(np.linspace(-0.12, 0.12, max(len(colors), 2)), 3))
    for kind, color in zip(kinds, colors):
        if kind == "beam":
            axis = "x" if depth[color] % 2 == 0 else "y"
            lane = LANES[lane_use[axis] % len(LANES)]
            lane_use[axis] += 1
            x, y = (0.0, lane) if axis == "x" else (lane, 0.0)
            poses.append(Pose(x, y, depth[color] * BEAM_THICKNESS, axis, BEAM_LENGTHS[-1]))
        else:
            poses.append(Pose(float(next(small)), -0.135, depth[color] * BEAM_THICKNESS))
    return poses
