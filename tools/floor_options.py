"""``--height`` and ``--tilt-max``: a receiver on a ground robot, at a known height over a level
floor (:mod:`~qada_gtsam.factors.level_floor`), for ``qada track``, ``qada survey`` and
``qada bound survey``."""

from __future__ import annotations

from typing import Annotated

import typer

HeightOption = Annotated[str | None, typer.Option(
    "--height", help="A receiver on a ground robot: its height over a level floor, Z+-S in m "
    "(world z; e.g. 0.30+-0.005), a prior on every pose. Z is taken as known; S is the spread "
    "of each pose's height about it (the floor's unevenness, the suspension).")]
TiltMaxOption = Annotated[float | None, typer.Option(
    "--tilt-max", help="With --height: a bound on the boresight's tilt from the world's up, "
    "degrees: poses beyond it are penalized (a mirror or flipped pose), those within are not "
    "pulled.")]


def level_floor_of(height: str | None, tilt_max_deg: float | None):
    """The :class:`~qada_gtsam.factors.level_floor.LevelFloor` of ``--height`` and
    ``--tilt-max`` (``None`` without ``--height``)."""
    from qada_gtsam.factors.level_floor import LevelFloor

    if height is None:
        if tilt_max_deg is not None:
            raise ValueError("--tilt-max goes with --height (the floor the receiver's tilt is "
                             "measured from)")
        return None
    return LevelFloor.parse(height, tilt_max_deg)
