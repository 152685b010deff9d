"""Trajectories in the TUM format (``t x y z qx qy qz qw``; t in s, positions in m, world frame),
which evo and most SLAM tools read, with an optional sidecar of per-epoch covariances.

Sidecar ``<name>.cov.csv`` (next to ``<name>.tum``): a header line, then per pose the stamp (s) and
the 21 upper-triangle entries (row-major) of the 6x6 covariance in GTSAM's tangent
``[omega, v]`` at the estimate (right perturbation: rad, then m in the receiver frame).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from qada_gtsam.rss_log import PoseTrack

_UPPER = np.triu_indices(6)
_COVARIANCE_HEADER = "t," + ",".join(f"c{i}{j}" for i, j in zip(*_UPPER, strict=True))


def covariance_path(tum_path: str | Path) -> Path:
    """The sidecar path of a TUM file."""
    path = Path(tum_path)
    return path.with_name(path.stem + ".cov.csv")


def _stamps_text(stamps_ns: NDArray[np.int64]) -> list[str]:
    """Seconds with all nine decimals, exact (no float rounding of large stamps)."""
    return [f"{int(s) // 1_000_000_000}.{int(s) % 1_000_000_000:09d}" for s in stamps_ns]


def write_tum(path: str | Path, track: PoseTrack, *,
              covariances: list[NDArray[np.float64] | None] | None = None,
              overwrite: bool = False) -> list[Path]:
    """Write ``track`` as TUM (and the covariance sidecar when given); refuse to replace existing
    files unless ``overwrite``. Returns the written paths."""
    path = Path(path)
    targets = [path] + ([covariance_path(path)] if covariances is not None else [])
    for target in targets:
        if target.exists() and not overwrite:
            raise FileExistsError(f"{target} exists; choose another output or pass --force")
    quaternions = Rotation.from_matrix(track.world_R_rx).as_quat()  # x, y, z, w
    stamps = _stamps_text(track.stamps_ns)
    values = np.column_stack([track.world_t_rx, quaternions])
    with path.open("w") as handle:  # a chunk of lines at a time (an hour's text is 85 MB)
        handle.write(_TUM_HEADER + "\n")
        for rows in _write_chunks(len(stamps)):
            handle.writelines(_TUM_FORMAT % (stamp, *row) + "\n" for stamp, row in
                              zip(stamps[rows], values[rows].tolist(), strict=True))
    if covariances is not None:
        with covariance_path(path).open("w") as handle:
            handle.write(_COVARIANCE_HEADER + "\n")
            for rows in _write_chunks(len(stamps)):
                upper = np.array([np.full(21, np.nan) if covariance is None
                                  else np.asarray(covariance)[_UPPER]
                                  for covariance in covariances[rows]]).reshape(-1, 21)
                handle.writelines(_COVARIANCE_FORMAT % (stamp, *row) + "\n" for stamp, row in
                                  zip(stamps[rows], upper.tolist(), strict=True))
    return targets


#: Poses whose lines :func:`write_tum` formats at once.
WRITE_CHUNK_LINES = 16384


def _write_chunks(count: int) -> list[slice]:
    return [slice(start, start + WRITE_CHUNK_LINES) for start in range(0, count, WRITE_CHUNK_LINES)]


_TUM_HEADER = "# t x y z qx qy qz qw (s, m; world_T_rx)"
_TUM_FORMAT = "%s " + " ".join(["%.9f"] * 7)
_COVARIANCE_FORMAT = "%s," + ",".join(["%.9e"] * 21)


def _tum_line(stamp: str, position: NDArray[np.float64], quaternion: NDArray[np.float64]) -> str:
    return _TUM_FORMAT % (stamp, *np.concatenate([position, quaternion]).tolist())


def _covariance_row(stamp: str, covariance: NDArray[np.float64] | None) -> str:
    values = np.full(21, np.nan) if covariance is None else np.asarray(covariance)[_UPPER]
    return _COVARIANCE_FORMAT % (stamp, *values.tolist())


class TumStream:
    """A TUM file (and its covariance sidecar) written one pose at a time, each line handed to
    the operating system whole as soon as it is written (``qada track --follow``): a reader,
    or the file after the process is killed, sees whole lines only. The sidecar's row is
    written before the pose's line, so that every pose in the TUM has its covariance.

    Parameters
    ----------
    path : str or Path
        The TUM file; the sidecar is :func:`covariance_path`.
    overwrite : bool
        Replace existing files (else ``FileExistsError`` before anything is written).
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False) -> None:
        self.path = Path(path)
        self.paths = [self.path, covariance_path(self.path)]
        for target in self.paths:
            if target.exists() and not overwrite:
                raise FileExistsError(f"{target} exists; choose another output or pass --force")
        self._cov = self.paths[1].open("wb", buffering=0)
        self._tum = self.path.open("wb", buffering=0)
        self._cov.write((_COVARIANCE_HEADER + "\n").encode())
        self._tum.write((_TUM_HEADER + "\n").encode())
        self.poses = 0

    def write(self, stamp_ns: int, world_R_rx: NDArray[np.float64],
              world_t_rx: NDArray[np.float64],
              covariance: NDArray[np.float64] | None = None) -> None:
        """One pose: rotation (3, 3), translation (3,) m, covariance (6, 6) in ``[omega, v]``
        or ``None`` (a row of NaN); one ``write`` call per line."""
        stamp = _stamps_text(np.array([stamp_ns], dtype=np.int64))[0]
        quaternion = Rotation.from_matrix(np.asarray(world_R_rx)[None]).as_quat()[0]
        self._cov.write((_covariance_row(stamp, covariance) + "\n").encode())
        self._tum.write((_tum_line(stamp, np.asarray(world_t_rx), quaternion) + "\n").encode())
        self.poses += 1

    def close(self) -> None:
        """Close both files."""
        self._tum.close()
        self._cov.close()


def read_tum(path: str | Path) -> PoseTrack:
    """Read a TUM file (comment lines start with ``#``)."""
    path = Path(path)
    stamps, rows = [], []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = text.split()
        if len(fields) != 8:
            raise ValueError(f"{path}:{number}: a TUM line has 8 fields (t x y z qx qy qz qw), "
                             f"got {len(fields)}")
        whole, _, fraction = fields[0].partition(".")
        try:
            stamps.append(int(whole) * 1_000_000_000 + int((fraction + "000000000")[:9]))
            rows.append([float(value) for value in fields[1:]])
        except ValueError:
            raise ValueError(f"{path}:{number}: not a number in {text!r}") from None
    if not rows:
        raise ValueError(f"{path} holds no poses")
    values = np.asarray(rows)
    return PoseTrack(np.asarray(stamps, dtype=np.int64),
                     Rotation.from_quat(values[:, 3:]).as_matrix(), values[:, :3])


def read_covariances(path: str | Path) -> list[NDArray[np.float64] | None]:
    """Read a covariance sidecar (``None`` for rows written without a covariance)."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    out: list[NDArray[np.float64] | None] = []
    for row in data[:, 1:]:
        if np.all(np.isnan(row)):
            out.append(None)
            continue
        matrix = np.zeros((6, 6))
        matrix[_UPPER] = row
        out.append(matrix + np.triu(matrix, 1).T)
    return out
