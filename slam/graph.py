"""The factor graph under iSAM2: bookkeeping of factors, removal, residual checks, marginals,
and the final batch Levenberg-Marquardt refinement.

Keys are GTSAM symbols: ``x`` keyframe poses, ``l`` point landmarks, ``r`` pipe runs (Pose3,
z along the axis), ``n`` net panels (OrientedPlane3).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np

from landmarks.association import chi2_gate
from slam.backend_config import SolverConfig
from slam.factors import whitened_chi2


def X(index: int) -> int:
    """Key of keyframe ``index``."""
    return gtsam.symbol("x", index)


def L(index: int) -> int:
    """Key of point landmark ``index``."""
    return gtsam.symbol("l", index)


def R(index: int) -> int:
    """Key of pipe run ``index``."""
    return gtsam.symbol("r", index)


def N(index: int) -> int:
    """Key of net panel ``index``."""
    return gtsam.symbol("n", index)


_READERS = {"x": "Pose3", "r": "Pose3", "l": "Point3", "n": "OrientedPlane3"}
_DIMS = {"x": 6, "r": 6, "l": 3, "n": 3}  # tangent dimension of each variable kind
# Levenberg-Marquardt schedule (GTSAM's defaults).
_LM_LAMBDA_INITIAL, _LM_LAMBDA_FACTOR, _LM_LAMBDA_MAX = 1e-5, 10.0, 1e5
_LM_TOLERANCE = 1e-5  # relative and absolute cost decrease that ends the iterations


def symbol_chr(key: int) -> str:
    """The symbol letter of a key (GTSAM keeps it in the key's top 8 bits)."""
    return chr(key >> 56)


# (whitened chi-square, degrees of freedom) of each measurement a factor holds, at some values.
PartsChi2 = Callable[[gtsam.Values], list[tuple[float, int]]]


@dataclass
class FactorRecord:
    """One factor handed to iSAM2, with what it came from."""

    factor: gtsam.NonlinearFactor
    tag: Any  # who owns it (e.g. the landmark and observations), for undoing an association
    added_update: int
    checked: bool  # False while its residual is still to be checked
    isam_index: int = -1
    removed: bool = False
    # For a factor holding several measurements (checked one by one): their chi-squares.
    parts: PartsChi2 | None = None
    failed: list[int] = field(default_factory=list)  # measurements whose check failed


class SlamGraph:
    """iSAM2 with a record of every factor, so wrong associations can be found and removed."""

    def __init__(self, config: SolverConfig) -> None:
        self.config = config
        params = gtsam.ISAM2Params()
        thresholds = gtsam.ISAM2ThresholdMap()
        landmark = config.landmark_relinearize_threshold
        pose = np.repeat(
            [config.relinearize_threshold, config.relinearize_translation_threshold], 3
        )
        for symbol, threshold in (
            ("x", pose),  # Pose3 tangent order: rotation, then translation
            ("l", np.full(3, landmark)),
            ("r", np.full(6, landmark)),
            ("n", np.full(3, landmark)),
        ):
            thresholds.insert((symbol, threshold))
        params.setRelinearizeThreshold(thresholds)
        params.relinearizeSkip = config.relinearize_skip
        self.isam = gtsam.ISAM2(params)
        # pybind11 copies a ``const Values&`` it hands to a Python callback (our custom
        # factors) unless that very Values is already a Python object. iSAM2 returns its
        # linearisation point by reference: holding it makes every relinearisation reuse it
        # instead of copying the whole estimate once per custom-factor evaluation (which made
        # the backend quadratic in the mission length).
        self._theta = self.isam.getLinearizationPoint()
        self.records: list[FactorRecord] = []
        self._new_records: list[FactorRecord] = []
        self._new_values = gtsam.Values()
        self._to_remove: list[FactorRecord] = []
        self._unchecked: deque[FactorRecord] = deque()  # in the order they entered iSAM2
        self.updates = 0
        self.update_ms: list[float] = []
        self._marginals: dict[int, tuple[int, np.ndarray]] = {}
        self._values: dict[int, Any] = {}  # estimates read since the last iSAM2 step

    # ------------------------------------------------------------ building

    def add_value(self, key: int, value: Any) -> None:
        """A new variable with its initial value (inserted at the next update)."""
        if self.has(key):
            raise ValueError(f"graph: variable {gtsam.DefaultKeyFormatter(key)} already exists")
        self._new_values.insert(key, value)

    def add(
        self,
        factor: gtsam.NonlinearFactor,
        tag: Any = None,
        check: bool = False,
        parts: PartsChi2 | None = None,
    ) -> FactorRecord:
        """Queue a factor; ``check`` asks for its residual to be checked some updates later,
        measurement by measurement with ``parts`` (else as a whole)."""
        record = FactorRecord(factor, tag, self.updates, checked=not check, parts=parts)
        self._new_records.append(record)
        return record

    def remove(self, record: FactorRecord) -> None:
        """Remove a factor at the next update (or drop it if it is still queued)."""
        if record in self._new_records:
            self._new_records.remove(record)
            record.removed = True
        elif not record.removed and record.isam_index >= 0:
            self._to_remove.append(record)

    def has(self, key: int) -> bool:
        """Whether ``key`` is in the graph or queued for it."""
        return self.isam.valueExists(key) or self._new_values.exists(key)

    def update(self) -> float:
        """Run one iSAM2 update with everything queued; returns its wall time in ms."""
        if not self._new_records and not self._to_remove and self._new_values.empty():
            return 0.0
        graph = gtsam.NonlinearFactorGraph()
        for record in self._new_records:
            graph.add(record.factor)
        params = gtsam.ISAM2UpdateParams()
        params.removeFactorIndices = [r.isam_index for r in self._to_remove]
        start = time.perf_counter()
        result = self.isam.update(graph, self._new_values, params)
        self._values = {}
        elapsed_ms = (time.perf_counter() - start) * 1e3
        for record, index in zip(self._new_records, result.getNewFactorsIndices(), strict=True):
            record.isam_index = int(index)
        for record in self._to_remove:
            record.removed = True
        self.records.extend(self._new_records)
        self._unchecked.extend(r for r in self._new_records if not r.checked)
        self._new_records, self._to_remove = [], []
        self._new_values = gtsam.Values()
        self.updates += 1
        self.update_ms.append(elapsed_ms)
        return elapsed_ms

    def relinearise(self) -> None:
        """One more iSAM2 step with nothing new (relinearises what moved since the last)."""
        self.isam.update()
        self._values = {}

    # ------------------------------------------------------------ reading

    def value(self, key: int) -> Any:
        """The current estimate of one variable (typed by its symbol).

        Cached until the next iSAM2 step: the association of one keyframe's observations
        reads the same few poses and landmarks many times, and the estimate only changes in
        an update.
        """
        cached = self._values.get(key)
        if cached is not None:
            return cached
        reader = _READERS[symbol_chr(key)]
        if not self.isam.valueExists(key):
            value = getattr(self._new_values, f"at{reader}")(key)
        elif reader == "OrientedPlane3":  # no typed single-key estimate in the wrapper for planes
            linear = self._theta.atOrientedPlane3(key)
            value = linear.retract(self.isam.getDelta().at(key))
        else:
            value = getattr(self.isam, f"calculateEstimate{reader}")(key)
        self._values[key] = value
        return value

    def values_of(self, keys: list[int]) -> gtsam.Values:
        """A Values holding the current estimate of ``keys``."""
        values = gtsam.Values()
        for key in keys:
            values.insert(key, self.value(key))
        return values

    def estimate(self) -> gtsam.Values:
        """The whole current estimate."""
        return self.isam.calculateEstimate()

    def marginal(self, key: int) -> np.ndarray:
        """Marginal covariance of ``key``, cached for ``marginals_every`` updates."""
        cached = self._marginals.get(key)
        if cached is not None and self.updates - cached[0] < self.config.marginals_every:
            return cached[1]
        covariance = self.isam.marginalCovariance(key)
        self._marginals[key] = (self.updates, covariance)
        return covariance

    def active_graph(self) -> gtsam.NonlinearFactorGraph:
        """Every factor in iSAM2 that has not been removed."""
        graph = gtsam.NonlinearFactorGraph()
        for record in self.records:
            if not record.removed:
                graph.add(record.factor)
        return graph

    # ------------------------------------------------------------ checks and refinement

    def due_checks(self, delay: int, probability: float) -> list[FactorRecord]:
        """Factors due for their check (``delay`` updates in) with a residual too large; for a
        factor of several measurements, ``failed`` says which."""
        failed = []
        while self._unchecked and self.updates - self._unchecked[0].added_update >= delay:
            record = self._unchecked.popleft()
            record.checked = True
            if record.removed:
                continue
            values = self.values_of(list(record.factor.keys()))
            if record.parts is None:
                parts = [(whitened_chi2(record.factor, values), record.factor.dim())]
            else:
                parts = record.parts(values)
            record.failed = [
                i for i, (chi2, dof) in enumerate(parts) if chi2 > chi2_gate(probability, dof)
            ]
            if record.failed:
                failed.append(record)
        return failed

    def batch_refine(self, max_iterations: int) -> tuple[gtsam.Values, float, float]:
        """Levenberg-Marquardt from the iSAM2 estimate: (values, iSAM2 cost, batch cost).

        The iterations run here rather than in ``gtsam.LevenbergMarquardtOptimizer``: that
        optimiser evaluates the factors on Values it owns, which pybind11 copies whole for
        every custom-factor call (see ``__init__``); here every linearisation and error
        evaluation sees a Values Python holds. The schedule is GTSAM's default one: damping
        ``lambda I`` from 1e-5, x10 after a rejected step and /10 after an accepted one,
        stopping when the cost decrease is below 1e-5 (relative or absolute) or lambda
        passes 1e5.
        """
        graph = self.active_graph()
        values = self.estimate()
        initial_cost = cost = float(graph.error(values))
        keys = values.keys()  # a KeyVector, not a dict
        dims = {key: _DIMS[symbol_chr(key)] for key in keys}
        damping = _LM_LAMBDA_INITIAL
        for _ in range(max_iterations):
            linear = graph.linearize(values)
            while damping <= _LM_LAMBDA_MAX:
                damped = gtsam.GaussianFactorGraph()
                damped.push_back(linear)
                for key, dim in dims.items():
                    noise = gtsam.noiseModel.Isotropic.Sigma(dim, 1.0 / np.sqrt(damping))
                    damped.add(gtsam.JacobianFactor(key, np.eye(dim), np.zeros(dim), noise))
                candidate = values.retract(damped.optimize())
                candidate_cost = float(graph.error(candidate))
                if candidate_cost <= cost:
                    break
                damping *= _LM_LAMBDA_FACTOR
            else:
                break  # no damping makes progress: at the optimum to numerical precision
            decrease = cost - candidate_cost
            values, cost = candidate, candidate_cost
            damping /= _LM_LAMBDA_FACTOR
            if decrease < _LM_TOLERANCE or decrease < _LM_TOLERANCE * (cost + decrease):
                break
        return values, initial_cost, cost
