"""The naive estimator the Kalman filter is compared with: a backward difference."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from modelfirst.systems.validation import check_positive


class BackwardDifference(LeafSystem):
    r"""Position and raw numerical velocity from sampled positions.

    .. pydrake_system::

        name: BackwardDifference
        input_ports:
        - measurement
        output_ports:
        - estimated_state

    Every ``period`` T [s]: :math:`\hat x_k = (y_k,\ (y_k - y_{k-1})/T)` — the
    unfiltered derivative of the course's pitfall ("dériver un signal bruité
    sans filtre"): its noise is σ√2/T. The first sample reports zero
    velocity; a non-finite sample is skipped (previous estimate held).
    """

    def __init__(self, *, period: float, initial=0.0):
        super().__init__()
        self._period = check_positive("period", period)
        self._y = self.DeclareVectorInputPort("measurement", 1)
        # (estimate position, estimate velocity, last sample, started)
        self._state = self.DeclareDiscreteState(BasicVector([initial, 0.0, initial, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "estimated_state",
            2,
            lambda context, out: out.SetFromVector(
                context.get_discrete_state(self._state).CopyToVector()[:2]
            ),
            prerequisites_of_calc={self.xd_ticket()},
        )

    def _update(self, context, discrete_state):
        y = self._y.Eval(context)[0]
        _, velocity, last, started = context.get_discrete_state(self._state).CopyToVector()
        if not np.isfinite(y):
            return
        velocity = (y - last) / self._period if started else 0.0
        discrete_state.get_mutable_vector(self._state).SetFromVector([y, velocity, y, 1.0])
