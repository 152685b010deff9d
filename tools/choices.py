"""The choice options of the commands as enums, so that typer lists and validates them.

``--mode [epoch|smooth|isam2|fixed-lag|ekf]`` is printed in the help, and a value outside the
choices ends in one line that lists them (exit 2), before any file is read. The library keeps
taking strings: the commands pass ``choice.value`` on. These enums are plain strings, imported
with the command line before the library (``--help`` loads neither numpy nor GTSAM);
``tests/test_cli_output.py`` checks that each holds exactly the choices the library accepts.
"""

from __future__ import annotations

from enum import StrEnum


class TrackMode(StrEnum):
    """``qada track --mode`` (:data:`qada_gtsam.pipelines.common.TRACK_MODES`)."""

    EPOCH = "epoch"
    SMOOTH = "smooth"
    ISAM2 = "isam2"
    FIXED_LAG = "fixed-lag"
    EKF = "ekf"


class Motion(StrEnum):
    """Motion prior (:data:`qada_gtsam.factors.motion.MOTION_MODELS`)."""

    CONSTANT_VELOCITY = "constant-velocity"
    RANDOM_WALK = "random-walk"


class Weighting(StrEnum):
    """Weighting of the normalized differences (:class:`qada_gtsam.factors.normdiff.Weighting`)."""

    SIGMA = "sigma"
    UNWEIGHTED = "unweighted"


class Robust(StrEnum):
    """Per-LED robust loss (:class:`qada_gtsam.factors.normdiff.Robust`)."""

    NONE = "none"
    HUBER = "huber"
    CAUCHY = "cauchy"


class Measurement(StrEnum):
    """Measurement (:class:`qada_gtsam.graphs.rss_graph.Measurement`)."""

    NORMDIFF = "normdiff"
    RSS = "rss"


class LambertianOrder(StrEnum):
    """Lambertian orders of ``--measurement rss`` (:class:`~qada_gtsam.graphs.rss_graph.OrderMode`)."""

    FIXED = "fixed"
    SHARED = "shared"
    PER_LED = "per-led"


class Solver(StrEnum):
    """Smoother of ``--mode smooth`` (:data:`qada_gtsam.smoothing.trajectory.SOLVERS`)."""

    AUTO = "auto"
    BATCHED = "batched"
    GRAPH = "graph"


class CalibrationKind(StrEnum):
    """``qada calibrate --kind`` (:data:`qada_gtsam.pipelines.calibrate.CALIBRATION_KINDS`)."""

    AUTO = "auto"
    BENCH = "bench"
    MOVING = "moving"


class Model(StrEnum):
    """Receiver model (:class:`qada_gtsam.intrinsics.ReceiverModel`)."""

    PAPER = "paper"
    AS_BUILT = "as-built"


class Scenario(StrEnum):
    """Scenarios of ``qada simulate``."""

    PAPER_OFFICE = "paper_office"
    PAPER_BENCH = "paper_bench"


class BagFormat(StrEnum):
    """Bag storage (:data:`qada_gtsam.tools.bags.BAG_FORMATS`)."""

    MCAP = "mcap"
    SQLITE3 = "sqlite3"
    ROS1 = "ros1"


class StudyMethod(StrEnum):
    """Estimator of ``qada montecarlo calibration|pose`` (each study refuses the ones it does
    not run, with the reason: pnp estimates no intrinsics)."""

    LSM = "lsm"
    LSM_WEIGHTED = "lsm-weighted"
    BAS = "bas"
    PNP = "pnp"


class TrajectoryMethod(StrEnum):
    """Factor weighting of ``qada montecarlo trajectory``."""

    LSM = "lsm"
    LSM_WEIGHTED = "lsm-weighted"


class PnpSolver(StrEnum):
    """OpenCV solver of ``--method pnp`` (:data:`qada_gtsam.baselines.pnp.PNP_SOLVERS`)."""

    SQPNP = "sqpnp"
    IPPE = "ippe"
    EPNP = "epnp"
    ITERATIVE = "iterative"


class StudyIntrinsics(StrEnum):
    """Intrinsics of ``qada montecarlo pose`` (:data:`qada_gtsam.experiments.pose_study.INTRINSICS_MODES`)."""

    EXACT = "exact"
    CALIBRATED = "calibrated"
    DESIGN = "design"


class CompareFigures(StrEnum):
    """``qada compare --only``."""

    FIG5A = "fig5a"
    FIG7 = "fig7"
    BOTH = "both"


def plain(*choices: str) -> tuple[str, ...]:
    """The choices as plain strings for the library (an enum member is a ``str`` subclass,
    which YAML and pickles of other processes should not see)."""
    return tuple(str(choice) for choice in choices)
