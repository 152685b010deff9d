"""Validating a logged IMU stream, with every skipped sample counted (as the RSS importer does).

Samples are taken in the order the bag holds them: one is kept when its stamp is later than
every earlier kept one (an equal stamp is a duplicate, an earlier one out of order) and its six
values are finite. Gaps, intervals longer than ``max_gap_samples`` sample periods of the IMU
file's rate, are counted (how many, and the seconds they miss); the estimators then bridge them
with the motion prior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qada_gtsam.rss_log import ImuTrack


@dataclass(frozen=True)
class ImuValidation:
    """The kept samples and what was skipped: ``skipped`` counts per reason (``non-finite``,
    ``duplicate``, ``out of order``); ``gaps`` and ``gap_seconds`` the stream's holes."""

    track: ImuTrack
    skipped: dict[str, int]
    gaps: int
    gap_seconds: float

    def summary(self) -> str:
        """One line, empty when nothing was skipped and nothing is missing."""
        parts = [f"{count} {reason}" for reason, count in self.skipped.items() if count]
        if self.gaps:
            parts.append(f"{self.gaps} gap(s) missing {self.gap_seconds:.2f} s")
        return ("IMU: skipped " + ", ".join(parts)) if parts else ""


def validate_imu(track: ImuTrack, update_rate: float,
                 max_gap_samples: float = 3.0) -> ImuValidation:
    """The clean, time-ordered stream of ``track`` (module docstring)."""
    stamps = np.asarray(track.stamps_ns, dtype=np.int64)
    values = np.column_stack([track.angular_velocity, track.linear_acceleration])
    finite = np.all(np.isfinite(values), axis=1)
    earlier = np.concatenate([[np.iinfo(np.int64).min],
                              np.maximum.accumulate(np.where(finite, stamps,
                                                             np.iinfo(np.int64).min))[:-1]])
    duplicate = finite & (stamps == earlier)
    backward = finite & (stamps < earlier)
    keep = finite & ~duplicate & ~backward
    kept = ImuTrack(stamps[keep], np.asarray(track.angular_velocity)[keep],
                    np.asarray(track.linear_acceleration)[keep])
    period_ns = 1e9 / update_rate
    steps = np.diff(kept.stamps_ns)
    holes = steps > max_gap_samples * period_ns
    skipped = {"non-finite": int((~finite).sum()), "duplicate": int(duplicate.sum()),
               "out of order": int(backward.sum())}
    return ImuValidation(kept, skipped, int(holes.sum()),
                         float(np.sum(steps[holes] - period_ns) * 1e-9))
