"""IO test unit (pythonfmu slave): F[1..N] = k * (theta - x), x relaxing towards theta with time constant tau.

x_i(t + H) = x_i(t) + H / tau * (theta_i - x_i): a second deterministic state for the resume tests. The
output F is computed in its getter from the current input (direct feedthrough); the outputs x[1..N] are the
state itself (no feedthrough), for comparisons with other masters whose feedthrough timing differs.
"""

import json

from pythonfmu.fmi2slave import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

N = 4


class IoVecSink(Fmi2Slave):
    description = "rebcosim IO test unit: vector sink"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.theta = [0.0] * N
        self.x = [0.0] * N
        self.k = 2.0
        self.tau = 0.5
        for i in range(N):
            self.register_variable(
                Real(
                    f"theta[{i + 1}]",
                    causality=Fmi2Causality.input,
                    getter=self._get(self.theta, i),
                    setter=self._set(self.theta, i),
                )
            )
        for i in range(N):
            self.register_variable(Real(f"F[{i + 1}]", causality=Fmi2Causality.output, getter=self._force(i)))
        for i in range(N):  # the state itself, an output without feedthrough
            self.register_variable(Real(f"x[{i + 1}]", causality=Fmi2Causality.output, getter=self._get(self.x, i)))
        for i in range(N - 1):  # one short on purpose: connecting theta[*] -> short[*] is a length mismatch
            self.register_variable(
                Real(f"short[{i + 1}]", causality=Fmi2Causality.input, getter=lambda: 0.0, setter=lambda value: None)
            )
        tunable = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
        self.register_variable(Real("k", **tunable))
        self.register_variable(Real("tau", **tunable))

    @staticmethod
    def _get(array, i):
        return lambda: array[i]

    @staticmethod
    def _set(array, i):
        def setter(value):
            array[i] = value

        return setter

    def _force(self, i):
        return lambda: self.k * (self.theta[i] - self.x[i])

    def do_step(self, current_time, step_size):
        for i in range(N):
            self.x[i] += step_size / self.tau * (self.theta[i] - self.x[i])
        return True

    def _get_fmu_state(self):
        return {"theta": list(self.theta), "x": list(self.x)}

    def _set_fmu_state(self, state):
        self.theta[:] = state["theta"]
        self.x[:] = state["x"]

    @staticmethod
    def _fmu_state_to_bytes(state):
        return json.dumps(state).encode("utf-8")  # Python floats as JSON: the shortest text of the same double

    @staticmethod
    def _fmu_state_from_bytes(state):
        return json.loads(bytes(state).decode("utf-8"))  # data only: reading it cannot run code
