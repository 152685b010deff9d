"""A bag as a distributed survey's log (:class:`~qada_gtsam.smoothing.distributed_survey.
LogSource`): the path travels to the worker, which reads the bag there (the workers see the
bags at the same paths as the client: a shared file system)."""

from __future__ import annotations

from dataclasses import dataclass

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.rss_log import LogEpochs, log_epochs


@dataclass(frozen=True)
class BagLogSource:
    """The RSS topic ``rss_topic`` of the bag at ``path`` (absolute)."""

    path: str
    rss_topic: str = "/qada/rss"

    def load(self, led_map: LedMap, receiver: ReceiverSpec) -> LogEpochs:
        """The bag's epochs built with ``led_map``."""
        from pathlib import Path

        from qada_gtsam.tools.bags import Topics, read_bag

        log = read_bag(Path(self.path), Topics(rss=self.rss_topic, ground_truth=None, imu=None))
        return log_epochs(log, led_map, receiver)
