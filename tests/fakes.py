"""Fake components for driving `cosim.runtime.master.Master` without FMUs.

Every call a fake receives is appended to a shared `log` list as a tuple
``(instance name, call, *details)`` so tests can assert the order of calls:

    ("Gain", "get")              get_outputs
    ("Gain", "set", (3.0,))      an input setter, with the values it was given
    ("Gain", "step", 3_000_000)  do_step, with t in ns
    ("Gain", "logged")           get_logged
    ("Gain", "initialize") / ("Gain", "close")

Times reach the fakes in seconds (floats); they are converted back to integer ns.
"""

from __future__ import annotations

import numpy as np

from cosim.errors import ComponentError

MS = 1_000_000  # ns


def to_ns(seconds: float) -> int:
    return round(seconds * 1e9)


class Fake:
    """Common plumbing: inputs held in `self.u`, calls logged, steps recorded."""

    feedthrough = False
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()

    def __init__(self, name: str, log: list):
        self.name = name
        self.log = log
        self.u = np.zeros(len(self.input_names))
        self.steps: list[tuple[int, int, tuple[float, ...]]] = []  # (t_ns, h_ns, inputs held)
        self.init_args: tuple[float, float] | None = None
        self.closed = 0
        self.pending_messages: list[tuple[str, str]] = []

    @property
    def logged_names(self) -> tuple[str, ...]:
        return tuple(self.input_names) + tuple(self.output_names)

    def _call(self, *what) -> None:
        self.log.append((self.name, *what))

    # -- the Component protocol ---------------------------------------------------------------

    def initialize(self, start: float, stop: float) -> None:
        self._call("initialize")
        self.init_args = (start, stop)

    def input_setter(self, index):
        index = np.array(index, dtype=np.intp)

        def set_inputs(values) -> None:
            self.u[index] = values
            self._call("set", tuple(float(v) for v in np.atleast_1d(values)))

        return set_inputs

    def get_outputs(self) -> np.ndarray:
        self._call("get")
        return np.array(self.outputs(), dtype=float)

    def get_logged(self) -> np.ndarray:
        self._call("logged")
        return np.concatenate([self.u, np.array(self.outputs(), dtype=float)])

    def do_step(self, t: float, h: float) -> None:
        t_ns, h_ns = to_ns(t), to_ns(h)
        self._call("step", t_ns)
        self.steps.append((t_ns, h_ns, tuple(float(v) for v in self.u)))
        self.advance(t_ns, h_ns)

    def drain_messages(self) -> list[tuple[str, str]]:
        out, self.pending_messages = self.pending_messages, []
        return out

    def close(self) -> None:
        self._call("close")
        self.closed += 1

    # -- what subclasses define ---------------------------------------------------------------

    def outputs(self) -> list[float]:
        return []

    def advance(self, t_ns: int, h_ns: int) -> None:
        pass

    # -- conveniences for assertions ----------------------------------------------------------

    @property
    def step_times_ms(self) -> list[float]:
        return [t / MS for t, _, _ in self.steps]

    @property
    def step_sizes_ms(self) -> list[float]:
        return [h / MS for _, h, _ in self.steps]

    @property
    def seen(self) -> list[float]:
        """The first input as held at each do_step."""
        return [u[0] for _, _, u in self.steps]


class Counter(Fake):
    """Source without feedthrough: n = number of steps taken so far, neg = -n."""

    output_names = ("n", "neg")

    def __init__(self, name: str, log: list):
        super().__init__(name, log)
        self.n = 0

    def outputs(self):
        return [self.n, -self.n]

    def advance(self, t_ns, h_ns):
        self.n += 1


class Gain(Fake):
    """Direct feedthrough: y = 10 * u, computed from the current input on every get."""

    feedthrough = True
    input_names = ("u",)
    output_names = ("y",)

    def outputs(self):
        return [10.0 * self.u[0]]


class Recorder(Fake):
    """No feedthrough; records the inputs it holds at each do_step (see `steps`/`seen`).

    Output y is the first input as held at its last do_step (a unit delay; 0 before).
    """

    input_names = ("u", "v")
    output_names = ("y",)

    def __init__(self, name: str, log: list):
        super().__init__(name, log)
        self.y = 0.0

    def outputs(self):
        return [self.y]

    def advance(self, t_ns, h_ns):
        self.y = float(self.u[0])


class Failing(Counter):
    """A Counter whose do_step raises `exc` at t = at_ns (before stepping)."""

    def __init__(self, name: str, log: list, at_ns: int, exc: BaseException):
        super().__init__(name, log)
        self.at_ns, self.exc = at_ns, exc

    def do_step(self, t, h):
        if to_ns(t) == self.at_ns:
            self._call("step-fails", to_ns(t))
            raise self.exc
        super().do_step(t, h)


def component_error(name: str, message: str = "diverged") -> ComponentError:
    return ComponentError(name, "fmi2DoStep", "Error", [message])


class RecordingObserver:
    """Keeps everything the master tells it (values copied: masters may reuse buffers)."""

    def __init__(self):
        self.values: list[tuple[int, int, np.ndarray]] = []  # (instance, t_ns, values)
        self.statuses: list[tuple[int, str, str]] = []
        self.finished: list = []

    def on_chunk(self, chunk):
        """Each row of the chunk, tick after tick and instance after instance, to `on_values`."""
        rows = [(int(t), i, v) for i, (ts, vs) in enumerate(zip(chunk.times, chunk.values)) for t, v in zip(ts, vs)]
        for t, i, v in sorted(rows, key=lambda row: row[:2]):
            self.on_values(i, t, v)

    def on_values(self, instance, t_ns, values):
        self.values.append((instance, t_ns, np.array(values, dtype=float)))

    def on_status(self, t_ns, level, message):
        self.statuses.append((t_ns, level, message))

    def on_finish(self, result):
        self.finished.append(result)

    def times(self, instance: int) -> list[int]:
        return [t for i, t, _ in self.values if i == instance]

    def series(self, instance: int) -> list[np.ndarray]:
        return [v for i, _, v in self.values if i == instance]
