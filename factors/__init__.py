"""GTSAM factors built on the QADA measurement model (installed as ``qada_gtsam.factors``): the
normalized differences' residual (:mod:`~qada_gtsam.factors.normdiff`) and its factors
(:mod:`~qada_gtsam.factors.normdiff_factors`), raw RSS with LED gain variables
(:mod:`~qada_gtsam.factors.rss`) and motion priors (:mod:`~qada_gtsam.factors.motion`). They
import the model and the observations (:mod:`qada_gtsam.epoch`) only; the estimators build their
graphs from them."""

from qada_gtsam.factors.normdiff import NormDiffModel, Robust, Weighting
from qada_gtsam.factors.normdiff_factors import pose_factor, pose_intrinsics_factor
from qada_gtsam.factors.rss import RssKeys, RssModel, gain_key, order_key, rss_factor

__all__ = ["NormDiffModel", "Robust", "RssKeys", "RssModel", "Weighting", "gain_key", "order_key",
           "pose_factor", "pose_intrinsics_factor", "rss_factor"]
