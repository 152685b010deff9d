"""Write an mcap message by message as a recorder does (the ``mcap`` package's ``Writer``, ROS 2
profile, CDR): the recordings that ``qada track --follow`` is tested and timed on.

``chunk_size=None`` writes no chunks (each message readable once written); a size in bytes
writes chunks of about that size, each readable only once it is closed. Every message is
flushed to the operating system as it is written (``flush_each``), so that a reader sees it
without waiting for Python's buffer.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from qada_gtsam.rss_log import RssLog
from qada_gtsam.tools.bags.topics import RSS_ARRAY_TYPE, typestore
from qada_gtsam.tools.bags.writer import RECEIVER_FRAME


def ros2_schema(writer: Writer, msgtype: str) -> int:
    """Register ``msgtype``'s ROS 2 message definition (with its dependencies) on ``writer``."""
    text, _ = typestore(2).generate_msgdef(msgtype, ros_version=2)
    return writer.register_schema(msgtype, "ros2msg", text.encode())


def rss_payload(stamp_ns: int, led_ids: np.ndarray, rss: np.ndarray) -> bytes:
    """One ``qada_msgs/QuadRssArray`` in CDR."""
    store = typestore(2)
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    message = store.types[RSS_ARRAY_TYPE](
        header=Header(stamp=Time(sec=int(stamp_ns // 1_000_000_000),
                                 nanosec=int(stamp_ns % 1_000_000_000)), frame_id=RECEIVER_FRAME),
        led_ids=np.asarray(led_ids, dtype=np.uint32),
        rss=np.asarray(rss, dtype=np.float64).ravel())
    return bytes(store.serialize_cdr(message, RSS_ARRAY_TYPE))


def write_live(path: str | Path, log: RssLog, *, speed: float | None = 1.0,
               chunk_size: int | None = None, topic: str = "/qada/rss",
               finish: bool = True, on_write: Callable[[int, int, float], None] | None = None,
               start_delay_s: float = 0.0) -> Path:
    """Write ``log``'s RSS into a new mcap at the log's own pace.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` to create (refused when it exists).
    log : RssLog
    speed : float or None
        Times the log's real time (1: its own pace; ``None``: as fast as it can).
    chunk_size : int, optional
        Chunk size, bytes (``None``: no chunks).
    topic : str
    finish : bool
        Write the summary and footer at the end (``False``: the recorder stops, the file ends
        after the last message, as after a crash).
    on_write : callable, optional
        Called as ``on_write(index, stamp_ns, wall_s)`` after each message is flushed
        (``time.time()``), for latency measurements.
    start_delay_s : float
        Wait before the first message, s (the header is written at once).

    Returns
    -------
    Path
    """
    path = Path(path)
    with path.open("xb") as stream:
        writer = Writer(stream, chunk_size=chunk_size or 1 << 20, use_chunking=chunk_size is not None,
                        compression=CompressionType.NONE if chunk_size is None
                        else CompressionType.ZSTD)
        writer.start(profile="ros2", library="qada-gtsam live_writer")
        channel = writer.register_channel(topic, "cdr", ros2_schema(writer, RSS_ARRAY_TYPE))
        stream.flush()
        time.sleep(start_delay_s)
        begin, first_ns = time.perf_counter(), None
        for index, epoch in enumerate(log.epochs):
            first_ns = epoch.stamp_ns if first_ns is None else first_ns
            if speed is not None:
                wait = (epoch.stamp_ns - first_ns) * 1e-9 / speed - (time.perf_counter() - begin)
                if wait > 0:
                    time.sleep(wait)
            writer.add_message(channel, epoch.stamp_ns,
                               rss_payload(epoch.stamp_ns, epoch.led_ids, epoch.rss),
                               epoch.stamp_ns, index)
            stream.flush()
            if on_write is not None:
                on_write(index, epoch.stamp_ns, time.time())
        if finish:
            writer.finish()
    return path
