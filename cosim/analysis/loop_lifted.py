"""The vision loop as the co-simulation samples it: a linear periodic system at the base step, lifted.

One image axis (or one eigen-direction of the planar pair), with ideal velocity tracking:

    plant       e <- e + n_p h u          every n_p base steps, u = its velocity input held over the step
    camera      a frame of e              every n_c base steps; delivers the frame of d frames earlier
    controller  u = -g s                  every n_v base steps, s = the camera's delivered frame
    compensator u passed on               every n_k base steps (optional; ideal at small signal)

Between its communication points an instance keeps its last outputs (zero-order hold), and a Jacobi
master reads a direct-feedthrough instance's output as computed from the previous tick's inputs
(docs/model.md section 6). g is
the loop gain lambda times the estimate scaling, complex when the estimated rotation is off:
(alpha / alpha_hat) e^(i (theta - theta_hat)) lambda on the planar pair.

Over one period P = lcm of the instance periods the loop is a linear map of its state (the plant's
error, the camera's delay line, every held output, the Jacobi registers); the loop is stable when that
monodromy matrix has spectral radius below 1. Built by stepping the same tick function the master runs
from each unit state, so the model is the sampling, not a transfer function fitted to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LoopTiming", "monodromy", "radius", "max_stable_scale", "run_loops"]


@dataclass(frozen=True)
class LoopTiming:
    """The loop's sampling. Periods are whole base steps; jacobi: one base step late per feedthrough stage."""

    base_s: float                   # the master's base step h, s
    camera_every: int               # camera frame period / h
    delay_frames: int               # the camera's frame delay d
    controller_every: int           # visual controller period / h
    plant_every: int                # plant period / h
    compensator_every: int | None = None   # compensator period / h; None: no compensator in the loop
    jacobi: bool = False

    @property
    def period(self) -> int:
        """Base steps of one period of the whole sampling pattern."""
        steps = [self.camera_every, self.controller_every, self.plant_every]
        if self.compensator_every:
            steps.append(self.compensator_every)
        return math.lcm(*steps)


# state layout: [e_reached, e_seen, frames (d, oldest first), camera_out, controller_out, compensator_out,
#                jacobi registers: camera_in, controller_in, compensator_in]
def _slots(t: LoopTiming) -> dict[str, slice | int]:
    names = ["e_next", "e_out"] + [f"frame{k}" for k in range(t.delay_frames)] + ["cam", "ctl"]
    if t.compensator_every:
        names.append("comp")        # a slot nothing writes would be a spurious pole at 1
    names += ["r_cam", "r_ctl"] + (["r_comp"] if t.compensator_every else [])
    return {n: k for k, n in enumerate(names)}


def _tick(x: np.ndarray, j: int, gain: complex, t: LoopTiming, ix: dict) -> np.ndarray:
    """One base tick of the master (Gauss-Seidel order, or Jacobi's one-step-late reads) on state x."""
    x = x.copy()
    d = t.delay_frames
    if j % t.plant_every == 0:
        x[ix["e_out"]] = x[ix["e_next"]]                 # the plant's outputs: its state at this point
    # what each stage reads: the current output of its source, or (Jacobi, feedthrough) last tick's
    camera_feedthrough = d == 0
    cam_in = x[ix["r_cam"]] if (t.jacobi and camera_feedthrough) else x[ix["e_out"]]
    if j % t.camera_every == 0:
        x[ix["cam"]] = cam_in if d == 0 else x[ix["frame0"]]
    ctl_in = x[ix["r_ctl"]] if t.jacobi else x[ix["cam"]]
    if j % t.controller_every == 0:
        x[ix["ctl"]] = -gain * ctl_in
    src = "ctl"
    if t.compensator_every:
        comp_in = x[ix["r_comp"]] if t.jacobi else x[ix["ctl"]]
        if j % t.compensator_every == 0:
            x[ix["comp"]] = comp_in
        src = "comp"
    plant_in = x[ix[src]]          # the plant has no feedthrough: even Jacobi hands it this tick's output
    if j % t.plant_every == 0:
        x[ix["e_next"]] = x[ix["e_out"]] + t.plant_every * t.base_s * plant_in
    # the steps: the camera's frame taken now enters its delay line
    if j % t.camera_every == 0 and d:
        for k in range(d - 1):
            x[ix[f"frame{k}"]] = x[ix[f"frame{k + 1}"]]
        x[ix[f"frame{d - 1}"]] = cam_in
    # Jacobi registers: what the feedthrough stages will read next tick (this tick's source outputs)
    x[ix["r_cam"]] = x[ix["e_out"]]
    x[ix["r_ctl"]] = x[ix["cam"]]
    if t.compensator_every:
        x[ix["r_comp"]] = x[ix["ctl"]]
    return x


def monodromy(gain: complex, timing: LoopTiming) -> np.ndarray:
    """The linear map of the loop's state over one period of the sampling, for loop gain `gain` (1/s)."""
    ix = _slots(timing)
    n = len(ix)
    cols = []
    for k in range(n):
        x = np.zeros(n, dtype=complex)
        x[k] = 1.0
        for j in range(timing.period):
            x = _tick(x, j, gain, timing, ix)
        cols.append(x)
    return np.array(cols).T


def radius(gain: complex, timing: LoopTiming) -> float:
    """Spectral radius of the monodromy: below 1 the loop converges, by this factor per period."""
    return float(np.max(np.abs(np.linalg.eigvals(monodromy(gain, timing)))))


def max_stable_scale(gains: list[complex], timing: LoopTiming, rel_tol: float = 1e-9) -> float:
    """The largest s for which every loop s * g (g in gains) is stable; the gains must be stable at s -> 0+."""
    def stable(s: float) -> bool:
        return all(radius(s * g, timing) < 1.0 for g in gains)

    lo, hi = 0.0, 1.0
    # the limit lies below lambda h = 2 for every gain; grow hi until unstable
    while stable(hi):
        lo, hi = hi, 2.0 * hi
        if hi * min(abs(g) for g in gains) * timing.base_s > 4.0 * timing.period:
            return math.inf
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def run_loops(timing: LoopTiming, e0, gains, ticks: int, on_control=None) -> np.ndarray:
    """Scalar loops side by side, each from its e0 (the start as the master sets it up: every input current).

    At every controller tick on_control(seen, gains) may return new gains (for adaptation); seen is the error
    each controller used there. Returns seen per controller tick, (n, number of loops); stops early once an
    error exceeds 1e6 times the largest |e0|.
    """
    ix = _slots(timing)
    gains = [complex(g) for g in gains]
    xs = []
    for e, g in zip(e0, gains):
        x = np.zeros(len(ix), dtype=complex)
        for name in ix:
            x[ix[name]] = e if name.startswith(("e_", "frame", "cam", "r_cam", "r_ctl")) else -g * e
        xs.append(x)
    bound = 1e6 * max(1e-300, max(abs(e) for e in e0))
    out = []
    for j in range(ticks):
        xs = [_tick(x, j, g, timing, ix) for x, g in zip(xs, gains)]
        if j % timing.controller_every == 0:
            seen = np.array([-x[ix["ctl"]] / g if g else x[ix["cam"]] for x, g in zip(xs, gains)])
            out.append(seen)
            if np.max(np.abs(seen)) > bound:
                break
            if on_control is not None:
                gains = [complex(g) for g in on_control(seen, gains)]
    return np.array(out)
