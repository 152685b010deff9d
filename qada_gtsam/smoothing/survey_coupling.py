"""The survey's coupling between the epochs and the LEDs (:mod:`~qada_gtsam.smoothing.map_survey`):
where its entries lie, fixed once per survey, and sums over the observations per LED."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
from numpy.typing import NDArray

from qada_gtsam.smoothing.batch_smoother import BLOCK


def summed_by(slots: NDArray[np.int64], values: NDArray[np.float64],
              count: int) -> NDArray[np.float64]:
    """``values`` (O, ...) summed per slot (O,) into (count, ...): ``np.add.at`` without its
    per-element cost."""
    flat = values.reshape(values.shape[0], -1)
    sums = np.stack([np.bincount(slots, weights=flat[:, column], minlength=count)
                     for column in range(flat.shape[1])], axis=-1)
    return sums.reshape((count, *values.shape[1:]))


@dataclass(frozen=True)
class CouplingPattern:
    """Where the entries of the coupling ``B`` (bK, 3M + P) between the epochs and the shared
    variables lie, fixed by which epochs saw which free LEDs: built once per survey, so that a
    linearization only fills ``B``'s entries, chunk by chunk, into its compressed columns
    (32-bit row indices). Column ``3 s + c`` of free LED ``s`` holds, for each of its
    observations in time order, the 6 pose rows of that epoch; the model vector's ``P``
    columns are dense.

    Attributes
    ----------
    indices, indptr : ndarray
        ``B``'s compressed-column structure.
    first : ndarray of int64, shape (O,)
        Per observation of a free LED (in row-major order of ``variable_of``), the position of
        its entry (pose row 0, LED coordinate 0).
    column_stride : ndarray of int64, shape (O,)
        The distance between its entries of successive LED coordinates.
    rows, columns : int
        ``B``'s shape.
    """

    indices: NDArray[np.int32]
    indptr: NDArray[np.int64]
    first: NDArray[np.int64]
    column_stride: NDArray[np.int64]
    rows: int
    columns: int

    @classmethod
    def of(cls, variable_of: NDArray[np.int64], leds: int, parameters: int,
           block: int = BLOCK) -> CouplingPattern:
        """From each padded observation's free-LED slot (K, N) (-1: none), ``block`` unknowns
        per epoch (the pose's 6 first)."""
        count = variable_of.shape[0]
        epochs, slot_of = np.nonzero(variable_of >= 0)
        slots = variable_of[epochs, slot_of]
        per_led = np.bincount(slots, minlength=leds)
        starts = np.concatenate([[0], np.cumsum(per_led)])
        order = np.argsort(slots, kind="stable")  # by LED, each in time order
        rank = np.empty(slots.size, dtype=np.int64)
        rank[order] = np.arange(slots.size) - starts[slots[order]]
        first = 18 * starts[slots] + 6 * rank
        column_stride = 6 * per_led[slots]
        pose_rows = np.arange(6, dtype=np.int64)
        led_rows = (block * epochs[order, None] + pose_rows).reshape(-1)  # every LED's, in turn
        parts, lengths = [], []
        for slot in range(leds):
            rows = led_rows[6 * starts[slot]:6 * starts[slot + 1]]
            parts += [rows] * 3
            lengths += [rows.size] * 3
        all_rows = np.arange(block * count, dtype=np.int64)
        parts += [all_rows] * parameters
        lengths += [all_rows.size] * parameters
        indices = (np.concatenate(parts) if parts else np.zeros(0, np.int64)).astype(np.int32)
        indptr = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)]).astype(np.int64)
        if indptr[-1] < 2**31:
            indptr = indptr.astype(np.int32)
        return cls(indices, indptr, first, column_stride, block * count, 3 * leds + parameters)

    def positions(self, observations: slice) -> NDArray[np.int64]:
        """Where the pose-LED blocks (O_c, 6, 3) of ``observations`` go in the data."""
        first, stride = self.first[observations], self.column_stride[observations]
        return (first[:, None, None] + np.arange(6)[None, :, None]
                + np.arange(3)[None, None, :] * stride[:, None, None])

    def matrix(self, data: NDArray[np.float64],
               coupling_k: NDArray[np.float64]) -> scipy.sparse.csc_matrix:
        """``B`` from the LEDs' entries ``data`` (filled at :meth:`positions`) and the model
        vector's dense columns ``coupling_k`` (K, b, P)."""
        parameters = coupling_k.shape[2]
        led_entries = self.indices.size - parameters * self.rows
        data[led_entries:] = np.moveaxis(coupling_k, 2, 0).reshape(-1)
        return scipy.sparse.csc_matrix((data, self.indices, self.indptr),
                                       shape=(self.rows, self.columns), copy=False)
