"""GTSAM factor on the raw quadrant RSS of one epoch, with LED gain variables (eq. 15).

The residual of LED ``j`` is ``W_j (kappa_j h_j(T, k, gamma_j) - y_j)``: ``h`` the channel gains of
:func:`~qada_gtsam.model.channel.channel_gain_jacobians`, ``kappa_j = Rp Pt_j`` (A) the LED's gain
and ``W_j`` the inverse Cholesky factor of ``sigma_eta^2 C + sigma_kappa^2 y_j y_j^T``
(:func:`~qada_gtsam.model.channel.rss_covariance`; the fluctuation term evaluated at the
observation, as the normalized-difference factors evaluate eq. 20). Unlike the normalized
differences this keeps the RSS sum, which the gains, shared by every epoch of a graph, make
usable without knowing any LED's power.

Variables: the ``Pose3`` ``world_T_rx``; optionally the intrinsics 3-vector ``[um, vm, h]`` (m);
one 1-vector per LED holding ``ln(kappa_j)`` (log gains: positive, and a prior on them is a
relative one) or the gains fixed; optionally Lambertian-order 1-vectors ``gamma`` (one shared by
all LEDs, or one per LED), else the map's orders. With an unknown noise level ``sigma_eta = 1``
in the RSS unit (right for a graph of RSS factors alone; the estimators give epochs of unknown
level an estimated one first, :func:`~qada_gtsam.per_epoch.noise_level.absolute_epochs`), and
covariances take the a-posteriori variance factor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.normdiff import Robust, robust_residuals
from qada_gtsam.model.channel import channel_gain_jacobians, rss_covariance

#: Robust thresholds on the 4-D Mahalanobis distance of a quad-tuple: the 95% radius of a
#: chi-square with 4 degrees of freedom.
RSS_ROBUST_THRESHOLD = 3.0802


def gain_key(led_id: int) -> int:
    """Key of the log-gain variable ``ln(kappa)`` of LED ``led_id``."""
    return gtsam.symbol("g", int(led_id))


def order_key(led_id: int | None = None) -> int:
    """Key of a Lambertian-order variable: the shared one (``None``) or LED ``led_id``'s."""
    return gtsam.symbol("o", 0) if led_id is None else gtsam.symbol("q", int(led_id))


@dataclass(frozen=True)
class RssModel:
    """What an RSS factor needs besides its keys.

    Attributes
    ----------
    epoch : EpochObservation
        With :attr:`~qada_gtsam.epoch.EpochObservation.raw`.
    receiver : ReceiverSpec
        Aperture, field of view, noise correlation.
    power_sigma : float
        ``sigma_kappa`` assumed for the per-epoch power fluctuation around the gains (0: none);
        needs the noise level.
    robust : Robust
        Per-LED m-estimator on the whitened 4-vector residual (threshold
        :data:`RSS_ROBUST_THRESHOLD` unless given), as the square-rooted residual of
        :func:`~qada_gtsam.factors.normdiff.robust_residuals`: the factor's error is
        ``sum rho(d_j)``, ``d_j`` the whitened residual's norm.
    robust_threshold : float, optional
    """

    epoch: EpochObservation
    receiver: ReceiverSpec
    power_sigma: float = 0.0
    robust: Robust = Robust.NONE
    robust_threshold: float | None = None

    def __post_init__(self) -> None:
        if self.epoch.raw is None:
            raise ValueError("the RSS measurement needs the raw quad-tuples of every epoch; "
                             "this epoch has none (use --measurement normdiff)")
        if self.power_sigma < 0:
            raise ValueError(f"power_sigma must be >= 0, got {self.power_sigma}")
        if self.power_sigma > 0 and self.epoch.raw.noise_std is None:
            raise ValueError("modelling the power fluctuation needs the absolute noise level: "
                             "state noise_std in the receiver file")

    @cached_property
    def leds(self) -> LedMap:
        """The epoch's LEDs (positions, normals, assumed orders)."""
        return self.epoch.led_map()

    @property
    def noise_std(self) -> float:
        """``sigma_eta`` (1 in the RSS unit when unknown)."""
        known = self.epoch.raw.noise_std
        return 1.0 if known is None else float(known)

    def whiteners(self) -> NDArray[np.float64]:
        """``W_j`` with ``W_j^T W_j`` the inverse covariance of LED ``j``'s RSS, shape (N, 4, 4)."""
        covariance = rss_covariance(self.epoch.raw.rss, self.noise_std,
                                    self.receiver.noise_correlation, self.power_sigma)
        return np.linalg.inv(np.linalg.cholesky(covariance))

    def predict(self, pose: gtsam.Pose3, k: NDArray[np.float64],
                orders: NDArray[np.float64] | None):
        """Channel gains of the epoch's LEDs and their Jacobians at ``pose``."""
        return channel_gain_jacobians(pose.rotation().matrix(), np.asarray(pose.translation()),
                                      self.leds, k, self.receiver, lambertian_orders=orders)


@dataclass(frozen=True)
class RssKeys:
    """The variables of one RSS factor; whatever has no key is held at the given values.

    Attributes
    ----------
    pose : int
    intrinsics : int, optional
        Else ``intrinsics_value`` is used.
    intrinsics_value : ndarray, shape (3,), optional
    gains : sequence of int, optional
        One log-gain key per LED of the epoch (in its order); else ``gain_values``.
    gain_values : ndarray, shape (N,), optional
        Fixed gains ``kappa`` (A).
    orders : sequence of int, optional
        One Lambertian-order key per LED (the same key repeated for a shared order); else the
        map's orders.
    """

    pose: int
    intrinsics: int | None = None
    intrinsics_value: NDArray[np.float64] | None = None
    gains: Sequence[int] | None = None
    gain_values: NDArray[np.float64] | None = None
    orders: Sequence[int] | None = None


class _RssResidual:
    """The ``CustomFactor`` callback: whitened residual (4N,) and the Jacobian of every key."""

    def __init__(self, model: RssModel, keys: RssKeys) -> None:
        count = len(model.epoch)
        if keys.intrinsics is None and keys.intrinsics_value is None:
            raise ValueError("give the intrinsics key or fixed intrinsics")
        if (keys.gains is None) == (keys.gain_values is None):
            raise ValueError("give either one gain key per LED or fixed gains")
        for name, items in (("gains", keys.gains), ("orders", keys.orders),
                            ("gain_values", keys.gain_values)):
            if items is not None and len(items) != count:
                raise ValueError(f"{name} needs one entry per LED of the epoch ({count}), "
                                 f"got {len(items)}")
        self.model = model
        self.keys = keys
        self.whiteners = model.whiteners()
        self.rss = model.epoch.raw.rss
        self.threshold = model.robust_threshold or RSS_ROBUST_THRESHOLD
        self.order_keys = list(dict.fromkeys(keys.orders)) if keys.orders is not None else []
        self.key_list = [keys.pose]
        if keys.intrinsics is not None:
            self.key_list.append(keys.intrinsics)
        self.key_list += list(keys.gains or []) + self.order_keys

    def __call__(self, factor: gtsam.CustomFactor, values: gtsam.Values,
                 jacobians: list[NDArray[np.float64]] | None) -> NDArray[np.float64]:
        keys = self.keys
        pose = values.atPose3(keys.pose)
        k = (values.atVector(keys.intrinsics) if keys.intrinsics is not None
             else keys.intrinsics_value)
        if keys.gains is not None:
            gains = np.exp([values.atVector(key)[0] for key in keys.gains])
        else:
            gains = np.asarray(keys.gain_values, dtype=np.float64)
        orders = None
        if keys.orders is not None:
            by_key = {key: values.atVector(key)[0] for key in self.order_keys}
            orders = np.array([by_key[key] for key in keys.orders])
        channel = self.model.predict(pose, k, orders)
        difference = gains[:, None] * channel.h - self.rss
        error, chain, _ = robust_residuals(difference, self.whiteners, self.model.robust,
                                           self.threshold)
        if jacobians is None:
            return error.reshape(-1)
        rows = chain * gains[:, None, None]  # M_j kappa_j per LED (M_j = W_j without a loss)
        count = len(gains)
        slot = 0
        jacobians[slot] = (rows @ channel.d_h_d_pose).reshape(-1, 6)
        if keys.intrinsics is not None:
            slot += 1
            jacobians[slot] = (rows @ channel.d_h_d_intrinsics).reshape(
                -1, channel.d_h_d_intrinsics.shape[-1])
        if keys.gains is not None:
            d_log_gain = np.einsum("nij,nj->ni", rows, channel.h)  # d / d ln(kappa_j)
            for led in range(count):
                slot += 1
                column = np.zeros((count, 4))
                column[led] = d_log_gain[led]
                jacobians[slot] = column.reshape(-1, 1)
        if keys.orders is not None:
            d_order = np.einsum("nij,nj->ni", rows, channel.d_h_d_order)
            for key in self.order_keys:
                slot += 1
                mine = np.array([led_key == key for led_key in keys.orders])
                jacobians[slot] = np.where(mine[:, None], d_order, 0.0).reshape(-1, 1)
        return error.reshape(-1)


def rss_factor(model: RssModel, keys: RssKeys) -> gtsam.CustomFactor:
    """The RSS factor of one epoch (see the module docstring), 4 rows per LED, unit noise model
    (whitening happens inside)."""
    residual = _RssResidual(model, keys)
    noise = gtsam.noiseModel.Unit.Create(4 * len(model.epoch))
    return gtsam.CustomFactor(noise, residual.key_list, residual)
