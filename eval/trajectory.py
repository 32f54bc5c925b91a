"""The trajectory type and its file formats (TUM, KITTI, EuRoC).

One home for trajectories: every module that holds a sequence of stamped poses uses
:class:`Trajectory`. numpy only, so metrics stay independent of GTSAM.

File conventions:
- TUM: ``t x y z qx qy qz qw`` per line, ``t`` in seconds (written with 9 decimals), ``#`` comments.
- KITTI: 12 numbers per line, the 3x4 row-major ``world_T_body``; no stamps (read as
  frame indices, 1 s apart, so a KITTI file round-trips).
- EuRoC: ``timestamp [ns], p_RS_R_x, p_RS_R_y, p_RS_R_z, q_RS_w, q_RS_x, q_RS_y, q_RS_z, ...``
  (the state ground-truth csv; extra columns are ignored).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

TrajectoryFormat = Literal["tum", "kitti", "euroc"]
NS_PER_S = 1_000_000_000


class TrajectoryFormatError(ValueError):
    """A trajectory file that does not parse; the message names the file and line."""


@dataclass(frozen=True)
class Trajectory:
    """Stamped poses ``world_T_body``: ``stamps_ns`` (N,) int64, ``poses`` (N, 4, 4) float64.

    A trajectory read from quaternions keeps them (``source_quats_xyzw``) so that writing it
    back gives the same numbers: quaternion -> matrix -> quaternion is not exact to the last bit.
    """

    stamps_ns: np.ndarray
    poses: np.ndarray
    source_quats_xyzw: np.ndarray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        stamps = np.asarray(self.stamps_ns, dtype=np.int64).reshape(-1)
        poses = np.asarray(self.poses, dtype=float)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or poses.shape[0] != stamps.shape[0]:
            raise ValueError(
                f"Trajectory: expected poses (N, 4, 4) matching {stamps.shape[0]} stamps, "
                f"got {poses.shape}"
            )
        object.__setattr__(self, "stamps_ns", stamps)
        object.__setattr__(self, "poses", poses)

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) translations of ``world_T_body``."""
        return self.poses[:, :3, 3]

    @property
    def stamps_s(self) -> np.ndarray:
        """Stamps in seconds (float64; use ``stamps_ns`` for exact arithmetic)."""
        return self.stamps_ns.astype(np.float64) / NS_PER_S

    def path_length_m(self) -> float:
        """Distance travelled along the positions."""
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def subset(self, indices: np.ndarray) -> Trajectory:
        """The poses at ``indices`` (an index array or boolean mask)."""
        quats = None if self.source_quats_xyzw is None else self.source_quats_xyzw[indices]
        return Trajectory(self.stamps_ns[indices], self.poses[indices], quats)

    def transformed(self, world2_T_world: np.ndarray) -> Trajectory:
        """The trajectory expressed in another world frame (left-multiplied)."""
        return Trajectory(self.stamps_ns, np.einsum("ij,njk->nik", world2_T_world, self.poses))

    @staticmethod
    def from_positions_quaternions(
        stamps_ns: np.ndarray, positions: np.ndarray, quats_xyzw: np.ndarray
    ) -> Trajectory:
        """Build from (N, 3) positions and (N, 4) quaternions in x y z w order."""
        positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        poses = np.tile(np.eye(4), (positions.shape[0], 1, 1))
        if positions.shape[0]:
            poses[:, :3, :3] = Rotation.from_quat(np.asarray(quats_xyzw, dtype=float)).as_matrix()
        poses[:, :3, 3] = positions
        quats = np.asarray(quats_xyzw, dtype=float).reshape(-1, 4).copy()
        return Trajectory(np.asarray(stamps_ns, dtype=np.int64), poses, quats)

    def quaternions_xyzw(self) -> np.ndarray:
        """(N, 4) unit quaternions in x y z w order (those read from a file, else w >= 0)."""
        if self.source_quats_xyzw is not None:
            return self.source_quats_xyzw
        if len(self) == 0:
            return np.zeros((0, 4))
        quats = Rotation.from_matrix(self.poses[:, :3, :3]).as_quat()
        quats[quats[:, 3] < 0] *= -1.0
        return quats


def _seconds_to_ns(token: str) -> int:
    # Decimal keeps every digit of the text: float seconds lose nanoseconds after ~1e8 s.
    return int((Decimal(token) * NS_PER_S).to_integral_value())


def _ns_to_seconds_text(stamp_ns: int) -> str:
    sign = "-" if stamp_ns < 0 else ""
    whole, frac = divmod(abs(int(stamp_ns)), NS_PER_S)
    return f"{sign}{whole}.{frac:09d}"


def _numeric_rows(
    path: Path, delimiter: str | None, expected: int, extra_allowed: bool = False
) -> list[tuple[int, list[str]]]:
    # TUM and KITTI rows have an exact count (a KITTI file must not read as TUM); EuRoC csvs
    # carry extra columns (velocities, biases) after the pose.
    rows = []
    with path.open() as handle:
        for number, line in enumerate(handle, start=1):
            text = line.strip()
            if not text or text.startswith(("#", "%")):
                continue
            parts = text.split(delimiter) if delimiter else text.split()
            tokens = [t for t in parts if t.strip()]
            if len(tokens) < expected or (len(tokens) > expected and not extra_allowed):
                wanted = f"at least {expected}" if extra_allowed else str(expected)
                raise TrajectoryFormatError(
                    f"{path}:{number}: expected {wanted} values, got {len(tokens)}"
                )
            rows.append((number, [t.strip() for t in tokens]))
    return rows


def _floats(path: Path, number: int, tokens: list[str]) -> list[float]:
    try:
        return [float(t) for t in tokens]
    except ValueError as error:
        raise TrajectoryFormatError(f"{path}:{number}: not a number ({error})") from None


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM file (``t x y z qx qy qz qw``, t in seconds)."""
    path = Path(path)
    rows = _numeric_rows(path, None, 8)
    stamps = np.array([_seconds_to_ns(tokens[0]) for _, tokens in rows], dtype=np.int64)
    values = np.array([_floats(path, n, tokens[1:8]) for n, tokens in rows]).reshape(-1, 7)
    return Trajectory.from_positions_quaternions(stamps, values[:, :3], values[:, 3:7])


def read_kitti(path: str | Path) -> Trajectory:
    """Read a KITTI pose file; stamps are frame indices in seconds (no stamps in the format)."""
    path = Path(path)
    rows = _numeric_rows(path, None, 12)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    for i, (number, tokens) in enumerate(rows):
        poses[i, :3, :] = np.array(_floats(path, number, tokens[:12])).reshape(3, 4)
    return Trajectory(np.arange(len(rows), dtype=np.int64) * NS_PER_S, poses)


def read_euroc(path: str | Path) -> Trajectory:
    """Read a EuRoC state csv (ns stamp, position, quaternion w x y z, ...)."""
    path = Path(path)
    rows = _numeric_rows(path, ",", 8, extra_allowed=True)
    stamps = []
    values = []
    for number, tokens in rows:
        try:
            stamps.append(int(tokens[0]))
        except ValueError:
            raise TrajectoryFormatError(f"{path}:{number}: stamp is not integer ns") from None
        values.append(_floats(path, number, tokens[1:8]))
    array = np.array(values).reshape(-1, 7)
    quats_xyzw = array[:, [4, 5, 6, 3]]
    return Trajectory.from_positions_quaternions(np.array(stamps), array[:, :3], quats_xyzw)


def format_tum(trajectory: Trajectory) -> str:
    """TUM text: 9-decimal seconds and full float precision for the pose."""
    lines = ["# t x y z qx qy qz qw"]
    for stamp, position, quat in zip(
        trajectory.stamps_ns, trajectory.positions, trajectory.quaternions_xyzw(), strict=True
    ):
        numbers = " ".join(repr(float(v)) for v in (*position, *quat))
        lines.append(f"{_ns_to_seconds_text(int(stamp))} {numbers}")
    return "\n".join(lines) + "\n"


def format_kitti(trajectory: Trajectory) -> str:
    """KITTI text: 3x4 row-major per line (stamps are dropped, as the format has none)."""
    return "".join(
        " ".join(repr(float(v)) for v in pose[:3, :].reshape(-1)) + "\n"
        for pose in trajectory.poses
    )


def format_euroc(trajectory: Trajectory) -> str:
    """EuRoC csv text with a header line."""
    lines = ["#timestamp [ns],p_x [m],p_y [m],p_z [m],q_w [],q_x [],q_y [],q_z []"]
    for stamp, position, quat in zip(
        trajectory.stamps_ns, trajectory.positions, trajectory.quaternions_xyzw(), strict=True
    ):
        numbers = ",".join(repr(float(v)) for v in (*position, quat[3], *quat[:3]))
        lines.append(f"{int(stamp)},{numbers}")
    return "\n".join(lines) + "\n"


_READERS = {"tum": read_tum, "kitti": read_kitti, "euroc": read_euroc}
_FORMATTERS = {"tum": format_tum, "kitti": format_kitti, "euroc": format_euroc}


def read_trajectory(path: str | Path, fmt: TrajectoryFormat = "tum") -> Trajectory:
    """Read a trajectory file in ``fmt``; raises FileNotFoundError or TrajectoryFormatError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: trajectory file not found")
    if fmt not in _READERS:
        raise TrajectoryFormatError(
            f"{path}: unknown format {fmt!r}, expected one of {sorted(_READERS)}"
        )
    return _READERS[fmt](path)


def format_trajectory(trajectory: Trajectory, fmt: TrajectoryFormat = "tum") -> str:
    """The file text of ``trajectory`` in ``fmt``."""
    return _FORMATTERS[fmt](trajectory)
