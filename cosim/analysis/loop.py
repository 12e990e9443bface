"""Loop analysis of a scenario's vision loop with python-control.

With ideal velocity tracking and exact vision estimates (p_hat = p) the
controller makes the image move at rho = s_d' - lambda e, so each image axis
is, at the controller period T, the discrete loop the co-simulation runs:

    e[k+1] = e[k] - lambda T e[k - d]

an integrator (the robot integrating the commanded velocity over one period,
zero-order hold) closed through the gain lambda and a delay of d periods: the
camera's frame delay, plus in a Jacobi master one base step per
direct-feedthrough instance around the loop (camera, controller, compensator).
Open loop: L(z) = lambda T / (z^d (z - 1)). Its largest stable lambda is found
from the closed-loop poles; margins and the convergence rate follow.

What it leaves out: the robot's dynamics (a dynamic robot without compensation
is not an ideal velocity servo), estimate errors (they scale the planar gain by
alpha / alpha_hat and rotate it by theta - theta_hat) and the adaptation itself.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ..fmu.model_description import has_feedthrough
from ..system.scenario import Scenario, instance_parameters
from ..system.system import NS_PER_S

__all__ = ["AxisAnalysis", "LoopAnalysis", "analyze_scenario", "loop_model", "max_stable_gain"]

AXES = ("x1", "y1", "d_I")


def loop_model(period_s: float, delay: int):
    """The open loop per unit gain, T / (z^d (z - 1)), as a python-control discrete transfer function."""
    import control
    integrator = control.tf([period_s], [1.0, -1.0], period_s)
    return integrator * control.tf([1.0], [1.0] + [0.0] * delay, period_s)


def _spectral_radius(gain: float, model) -> float:
    import control
    return float(np.max(np.abs(control.poles(control.feedback(gain * model, 1)))))


def max_stable_gain(period_s: float, delay: int, rel_tol: float = 1e-9) -> float:
    """The largest lambda (1/s) for which the loop's closed-loop poles stay inside the unit circle."""
    model = loop_model(period_s, delay)
    lo, hi = 0.0, 4.0 / period_s          # lambda T = 2 is the limit without delay; delay only lowers it
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _spectral_radius(mid, model) < 1.0 else (lo, mid)
    return lo


@dataclass
class AxisAnalysis:
    axis: str
    gain: float                   # lambda, 1/s
    max_gain: float               # largest stable lambda, 1/s
    gain_margin: float            # max_gain / gain
    phase_margin_deg: float
    pole_radius: float            # largest closed-loop pole magnitude
    rate: float                   # convergence rate -ln(radius) / T, 1/s (negative: divergence)

    @property
    def stable(self) -> bool:
        return self.pole_radius < 1.0


@dataclass
class LoopAnalysis:
    scenario: str
    controller: str
    period_s: float
    delay_periods: int
    delay_sources: list[str]
    exact: bool                    # False: a delay was rounded up to whole controller periods
    axes: list[AxisAnalysis]

    def lines(self) -> list[str]:
        out = [f"scenario          {self.scenario}",
               f"controller        {self.controller}, period T = {self.period_s * 1e3:g} ms",
               f"loop delay        d = {self.delay_periods} period(s)"
               + (f" ({', '.join(self.delay_sources)})" if self.delay_sources else " (none)")
               + ("" if self.exact else ", rounded up to whole periods"),
               "model per axis    e[k+1] = e[k] - lambda T e[k-d]   (ideal velocity tracking, p_hat = p)",
               "",
               f"{'axis':5s} {'lambda':>9s} {'max lambda':>11s} {'gain margin':>12s} {'phase margin':>13s} "
               f"{'pole |z|':>9s} {'rate':>9s} {'1% time':>9s}  verdict"]
        for a in self.axes:
            t1 = f"{math.log(100) / a.rate:.3g} s" if a.rate > 0 else "-"
            pm = f"{a.phase_margin_deg:.1f} deg" if math.isfinite(a.phase_margin_deg) else "-"
            out.append(f"{a.axis:5s} {a.gain:9.4g} {a.max_gain:11.4g} {a.gain_margin:11.3g}x {pm:>13s} "
                       f"{a.pole_radius:9.5f} {a.rate:7.3g}/s {t1:>9s}  "
                       + ("stable" if a.stable else "UNSTABLE"))
        out.append("")
        out.append("rate = -ln|z|/T, the predicted exponential convergence of |e| (continuous limit: lambda).")
        return out


def _source_of(scenario: Scenario, target: str, inp: str) -> str | None:
    return next((c.source for c in scenario.system.connections
                 if c.target == target and c.input in (inp, f"{inp}[1]")), None)


def _loop_instances(scenario: Scenario, controller: str) -> list[str]:
    """The instances on the path from the controller's output back to its image input."""
    edges: dict[str, set[str]] = {}
    for c in scenario.system.connections:
        edges.setdefault(c.source, set()).add(c.target)
    camera = _source_of(scenario, controller, "s")
    # breadth-first from the controller to the camera: the loop through the robot
    prev, frontier = {controller: None}, [controller]
    while frontier and camera not in prev:
        nxt = []
        for n in frontier:
            for m in sorted(edges.get(n, ())):
                if m not in prev:
                    prev[m] = n
                    nxt.append(m)
        frontier = nxt
    if camera not in prev:
        return []
    path, n = [], camera
    while n is not None:
        path.append(n)
        n = prev[n]
    return path[::-1]


def _parameter(scenario: Scenario, instance: str, name: str, index: int | None = None):
    params = instance_parameters(scenario, instance)
    return params[name if index is None else f"{name}[{index}]"]


def analyze_scenario(scenario: Scenario) -> LoopAnalysis:
    """Stability, margins and convergence rate of `scenario`'s vision loop, per image axis."""
    import control

    system = scenario.system
    vc = system.roles.visual_controller
    if vc is None:
        raise ValueError(f"scenario {scenario.name} has no VisualController instance to analyze")
    camera = _source_of(scenario, vc, "s")
    T_ns = system.instance(vc).step_ns
    delay_ns, sources = 0, []
    if camera is not None:
        frames = int(_parameter(scenario, camera, "delay_frames"))
        if frames:
            delay_ns += frames * system.instance(camera).step_ns
            sources.append(f"camera {frames} frame(s) of {system.instance(camera).step_ns / 1e6:g} ms")
    if system.algorithm == "jacobi":
        loop = _loop_instances(scenario, vc)
        ft = [n for n in loop if has_feedthrough(scenario.model_descriptions[n])]
        if ft:
            delay_ns += len(ft) * system.base_step_ns
            sources.append(f"Jacobi: {len(ft)} base step(s) through {', '.join(ft)}")
    d = -(-delay_ns // T_ns)
    T = T_ns / NS_PER_S
    model = loop_model(T, d)
    max_gain = max_stable_gain(T, d)
    axes = []
    for k, axis in enumerate(AXES, start=1):
        lam = float(_parameter(scenario, vc, "lambda", k))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")      # the frd fallback warns; its numbers are fine here
            _, pm, _, _ = control.margin(lam * model)
        radius = _spectral_radius(lam, model)
        axes.append(AxisAnalysis(axis, lam, max_gain, max_gain / lam, float(pm), radius, -math.log(radius) / T))
    return LoopAnalysis(scenario.name, vc, T, d, sources, delay_ns % T_ns == 0, axes)
