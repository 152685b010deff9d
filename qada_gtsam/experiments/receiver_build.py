"""How a study's simulated receiver is built (quadrant gains, dead cross, luminaires) and which
receiver model its estimators calibrate (``--quadrant-gains``, ``--quadrant-gap``,
``--led-radius``, ``--model``)."""

from __future__ import annotations

from dataclasses import dataclass

from qada_gtsam.graphs.rss_graph import parse_choice
from qada_gtsam.intrinsics import ReceiverModel
from qada_gtsam.simulation import AsBuiltTruth


@dataclass(frozen=True)
class ReceiverBuildSettings:
    """Receiver fields of a study.

    Attributes
    ----------
    quadrant_gains : tuple of 4 float, optional
        Relative quadrant gains of the simulated receiver (default: equal).
    quadrant_gap : float
        Its dead cross, m.
    led_radius : float
        Radius of the simulated luminaires, m; the estimators' map states it.
    model : {"paper", "as-built"}
        The parameters a calibrating estimator estimates.
    """

    quadrant_gains: tuple[float, float, float, float] | None = None
    quadrant_gap: float = 0.0
    led_radius: float = 0.0
    model: str = "paper"

    def as_built(self) -> AsBuiltTruth:
        """The simulated build."""
        return AsBuiltTruth(self.quadrant_gains or (1.0, 1.0, 1.0, 1.0), self.quadrant_gap,
                            self.led_radius)


def check_receiver_build(study: ReceiverBuildSettings) -> None:
    """Validate the receiver fields (a ``ValueError`` names the bad option)."""
    parse_choice(ReceiverModel, study.model, "--model")
    study.as_built()
    if study.model == ReceiverModel.AS_BUILT and getattr(study, "measurement", "normdiff") != "normdiff":
        raise ValueError("--model as-built calibrates from the normalized differences: use "
                         "--measurement normdiff")
