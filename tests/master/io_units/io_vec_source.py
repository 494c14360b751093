"""IO test unit (pythonfmu slave): a vector state theta[1..N] driven by a vector input F[1..N].

theta_i(t + H) = theta_i(t) + H * (rate_i - gain * F_i), rate_i = omega * i: explicit and deterministic, so a
run through the master can be compared bit for bit with a resumed one. Parameters of each FMI type exercise
the scenario's type checks (Real gain/offset, Integer count, Boolean flag, String label).
"""

import json

from pythonfmu.fmi2slave import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String

N = 4


class IoVecSource(Fmi2Slave):
    description = "rebcosim IO test unit: vector source"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.theta = [0.0] * N
        self.F = [0.0] * N
        self.gain = 1.0
        self.omega = 0.5
        self.offset = 0.0
        self.count = 1
        self.flag = False
        self.label = "source"
        self.energy = 0.0
        for i in range(N):
            self.register_variable(
                Real(f"theta[{i + 1}]", causality=Fmi2Causality.output, getter=self._get(self.theta, i))
            )
        for i in range(N):
            self.register_variable(
                Real(
                    f"F[{i + 1}]",
                    causality=Fmi2Causality.input,
                    getter=self._get(self.F, i),
                    setter=self._set(self.F, i),
                )
            )
        tunable = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
        self.register_variable(Real("gain", **tunable))
        self.register_variable(Real("omega", **tunable))
        self.register_variable(Real("offset", **tunable))
        self.register_variable(Integer("count", **tunable))
        self.register_variable(Boolean("flag", **tunable))
        self.register_variable(String("label", **tunable))
        self.register_variable(Real("energy", causality=Fmi2Causality.output))
        self.steps = 0
        self.register_variable(Integer("steps", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))

    @staticmethod
    def _get(array, i):
        return lambda: array[i]

    @staticmethod
    def _set(array, i):
        def setter(value):
            array[i] = value

        return setter

    def do_step(self, current_time, step_size):
        for i in range(N):
            self.theta[i] += step_size * (self.omega * (i + 1) - self.gain * self.F[i])
        self.energy = 0.5 * sum(x * x for x in self.theta) + self.offset
        self.steps += 1
        return True

    def _get_fmu_state(self):
        return {"theta": list(self.theta), "F": list(self.F), "energy": self.energy, "steps": self.steps}

    def _set_fmu_state(self, state):
        self.theta[:] = state["theta"]
        self.F[:] = state["F"]
        self.energy = state["energy"]
        self.steps = state["steps"]

    @staticmethod
    def _fmu_state_to_bytes(state):
        return json.dumps(state).encode("utf-8")  # Python floats as JSON: the shortest text of the same double

    @staticmethod
    def _fmu_state_from_bytes(state):
        return json.loads(bytes(state).decode("utf-8"))  # data only: reading it cannot run code
