"""Loop analysis of a scenario's vision loop: stability limits, margins, rate, and what it cannot decide.

With ideal velocity tracking the controller makes the image move at
(alpha / alpha_hat) Rz(theta - theta_hat) rho with rho = s_d' - lambda e: with
exact estimates each image axis is, at one sampling period T, the loop

    e[k+1] = e[k] - lambda T e[k - d]

(`loop_model`, `max_stable_gain`). The analysis itself runs the loop as the co-simulation
samples it (`loop_lifted`): the camera's frame period with its zero-order hold
when it is slower than the controller, the frame delay, the controller's,
compensator's and plant's own periods, Jacobi's one-step-late reads of
direct-feedthrough instances, and the initial estimates' gain scaling
alpha / alpha_hat and rotation theta - theta_hat on the planar pair.

What the linear model cannot decide is reported as such, not as stable:
the dynamic robot (not a velocity servo); adaptation along a moving target
(there p_hat moves at first order in e); and, for a fixed target, adaptation
whose drift can carry the gain past the limit. With law A and a fixed target,
p_hat' = -gamma^-1 phi^T e is quadratic in e and only raises the gain
(alpha_hat falls): the analysis estimates by how much from the linear loop's
error energy, starting from the scenario's initial image error.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from .. import geometry
from ..fmu.model_description import has_feedthrough
from ..system.scenario import Scenario, instance_parameters
from ..system.system import NS_PER_S
from .loop_lifted import LoopTiming, max_stable_scale, radius, run_loops

__all__ = ["AxisAnalysis", "LoopAnalysis", "analyze_scenario", "loop_model", "loop_timing", "max_stable_gain",
           "adaptation_drift", "Drift"]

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
    max_gain: float               # largest stable lambda at the scenario's sampling and initial estimates, 1/s
    gain_margin: float            # max_gain / gain
    phase_margin_deg: float       # NaN where the sampling has no single-rate equivalent
    pole_radius: float            # largest closed-loop pole magnitude, per controller period
    rate: float                   # convergence rate -ln(radius) / T, 1/s (negative: divergence)
    verdict: str = ""             # "stable", "UNSTABLE" or "undecided" (the reasons: LoopAnalysis.notes)

    @property
    def stable(self) -> bool:
        """What the linear model says, whatever it leaves out."""
        return self.pole_radius < 1.0


@dataclass
class LoopAnalysis:
    scenario: str
    controller: str
    period_s: float
    delay_periods: int
    delay_sources: list[str]
    exact: bool                    # False: the delay is not a whole number of controller periods
    axes: list[AxisAnalysis]
    timing: LoopTiming | None = None
    kappa: float = 1.0             # alpha / alpha_hat(0)
    rotation_deg: float = 0.0      # theta - theta_hat(0)
    notes: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        t = self.timing
        out = [f"scenario          {self.scenario}",
               f"controller        {self.controller}, period T = {self.period_s * 1e3:g} ms",
               f"loop delay        d = {self.delay_periods} period(s)"
               + (f" ({', '.join(self.delay_sources)})" if self.delay_sources else " (none)")
               + ("" if self.exact else ", not a whole number of controller periods")]
        if t is not None:
            h = t.base_s * 1e3
            out.append(f"sampling          base step {h:g} ms; camera every {t.camera_every * h:g} ms (held between "
                       f"frames), controller {t.controller_every * h:g} ms"
                       + (f", compensator {t.compensator_every * h:g} ms" if t.compensator_every else "")
                       + f", plant {t.plant_every * h:g} ms" + (", Jacobi" if t.jacobi else ", Gauss-Seidel"))
        out += [f"estimates         alpha/alpha_hat = {self.kappa:.4g}, theta - theta_hat = {self.rotation_deg:.3g} deg"
                " (initial values: the loop gain is scaled and, on x1-y1, rotated by them)",
                "model per axis    e[k+1] = e[k] - g T e[k-d] as sampled (ideal velocity tracking), "
                "g = the scaled lambda",
                "",
                f"{'axis':5s} {'lambda':>9s} {'max lambda':>11s} {'gain margin':>12s} {'phase margin':>13s} "
                f"{'pole |z|':>9s} {'rate':>9s} {'1% time':>9s}  verdict"]
        for a in self.axes:
            t1 = f"{math.log(100) / a.rate:.3g} s" if a.rate > 0 else "-"
            pm = f"{a.phase_margin_deg:.1f} deg" if math.isfinite(a.phase_margin_deg) else "-"
            out.append(f"{a.axis:5s} {a.gain:9.4g} {a.max_gain:11.4g} {a.gain_margin:11.3g}x {pm:>13s} "
                       f"{a.pole_radius:9.5f} {a.rate:7.3g}/s {t1:>9s}  {a.verdict}")
        out.append("")
        out.append("rate = -ln|z|/T, the predicted exponential convergence of |e| (continuous limit: lambda).")
        out += [f"note: {n}" for n in self.notes]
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


def _vector(params: dict, name: str, n: int) -> np.ndarray:
    return np.array([float(params[f"{name}[{k}]"]) for k in range(1, n + 1)])


def loop_timing(scenario: Scenario) -> LoopTiming:
    """The sampling of `scenario`'s vision loop: every instance's period in base steps, delay, algorithm."""
    system = scenario.system
    vc = system.roles.visual_controller
    camera = _source_of(scenario, vc, "s")
    loop = _loop_instances(scenario, vc)
    plant = next((n for n in loop if n == system.roles.plant), system.roles.plant)
    comp = system.roles.compensator if system.roles.compensator in loop else None
    h = system.base_step_ns

    def every(name):
        return system.instance(name).step_ns // h

    return LoopTiming(base_s=h / NS_PER_S, camera_every=every(camera),
                      delay_frames=int(_parameter(scenario, camera, "delay_frames")),
                      controller_every=every(vc), plant_every=every(plant),
                      compensator_every=every(comp) if comp else None, jacobi=system.algorithm == "jacobi")


def _initial_error(scenario: Scenario) -> np.ndarray | None:
    """The image error at t = 0 (px) for a fixed target: the tool's features against the target's; None otherwise."""
    roles = scenario.system.roles
    if not (roles.target and roles.target_camera and roles.camera and roles.plant):
        return None
    target = instance_parameters(scenario, roles.target)
    if int(target["shape"]) != 0:
        return None
    plant = instance_parameters(scenario, roles.plant)
    p0 = geometry.forward_kinematics(_vector(plant, "q0", 3), float(plant["l1"]), float(plant["l2"]), float(plant["h"]))

    def features(cam, p):
        c = instance_parameters(scenario, cam)
        return geometry.project(p, float(c["theta"]), float(c["alpha"]), _vector(c, "o", 2), _vector(c, "t_c", 3),
                                float(c["d_x"]))

    return features(roles.camera, p0) - features(roles.target_camera, _vector(target, "centre", 3))


@dataclass(frozen=True)
class Drift:
    """Law A's estimate drift along the loop's response from the initial image error (fixed target)."""

    e0_px: np.ndarray           # initial image error
    rise: tuple[float, float]   # largest relative rise of the loop gain, (x1-y1, d_I)
    diverged_at_s: float        # NaN: the adapted loop converged within the horizon


def adaptation_drift(scenario: Scenario, timing: LoopTiming, axis_gains: list[float],
                     horizon_s: float = 10.0) -> Drift | None:
    """Law A, fixed target: the loops of x1, y1, d_I run with p_hat adapting as the controller does.

    With rho = -lambda e, p_hat' = -gamma^-1 phi^T e gives p_hat1' = gamma1^-1 (lambda1 e1^2 + lambda2 e2^2),
    p_hat2' = -gamma2^-1 (lambda1 - lambda2) e1 e2 and p_hat3' = gamma3^-1 lambda3 e3^2 (forward Euler at the
    controller period, on the error the controller sees). The planar gain scales with |p_hat[1:2]|, the
    d_I gain with p_hat3, so a drift feeds back into the loop it comes from. Each axis runs as its own loop
    (a rotation error's coupling of x1 and y1 is left out here). None where this does not apply.
    """
    vc = scenario.system.roles.visual_controller
    params = instance_parameters(scenario, vc)
    e0 = _initial_error(scenario)
    if int(params["law"]) != 0 or e0 is None:
        return None
    lam, gamma = _vector(params, "lambda", 3), _vector(params, "gamma", 3)
    th, al = float(params["theta_hat0"]), float(params["alpha_hat0"])
    p0 = np.array([math.cos(th), math.sin(th), 1.0]) / al
    p = p0.copy()
    T_v = timing.controller_every * timing.base_s
    rise = [0.0, 0.0]

    def adapt(seen, gains):
        e1, e2, e3 = seen.real
        p[0] += T_v * (lam[0] * e1 * e1 + lam[1] * e2 * e2) / gamma[0]
        p[1] -= T_v * (lam[0] - lam[1]) * e1 * e2 / gamma[1]
        p[2] += T_v * lam[2] * e3 * e3 / gamma[2]
        r12, r3 = float(np.hypot(*p[:2]) / np.hypot(*p0[:2])), float(p[2] / p0[2])
        rise[0], rise[1] = max(rise[0], r12 - 1.0), max(rise[1], r3 - 1.0)
        return [axis_gains[0] * r12, axis_gains[1] * r12, axis_gains[2] * r3]

    ticks = int(min(horizon_s, scenario.system.stop_ns / NS_PER_S) / timing.base_s)
    seen = run_loops(timing, e0, axis_gains, ticks, adapt)
    grew = np.abs(seen).max(axis=1) > 1e3 * np.abs(e0).max()
    diverged = float(np.argmax(grew) * T_v) if grew.any() else math.nan
    return Drift(e0, (rise[0], rise[1]), diverged)


def _phase_margin(timing: LoopTiming, gain: float, rotation_deg: float, jacobi_steps: int) -> float:
    """Phase margin of the single-rate equivalent (period = the slowest sampler), NaN where there is none."""
    import control
    periods = [timing.camera_every, timing.controller_every, timing.plant_every]
    if timing.compensator_every:
        periods.append(timing.compensator_every)
    slow = max(periods)
    delay_steps = timing.delay_frames * timing.camera_every + jacobi_steps
    if any(slow % p for p in periods) or delay_steps % slow or (timing.delay_frames and timing.camera_every != slow):
        return math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # the frd fallback warns; its numbers are fine here
        _, pm, _, _ = control.margin(gain * loop_model(slow * timing.base_s, delay_steps // slow))
    return float(pm) - abs(rotation_deg)


def analyze_scenario(scenario: Scenario) -> LoopAnalysis:
    """Stability, margins, convergence rate and verdict of `scenario`'s vision loop, per image axis."""
    system = scenario.system
    vc = system.roles.visual_controller
    if vc is None:
        raise ValueError(f"scenario {scenario.name} has no VisualController instance to analyze")
    camera = _source_of(scenario, vc, "s")
    if camera is None:
        raise ValueError(f"scenario {scenario.name}: nothing feeds {vc}.s, so there is no vision loop to analyze")
    T_ns = system.instance(vc).step_ns
    delay_ns, sources, jacobi_steps = 0, [], 0
    frames = int(_parameter(scenario, camera, "delay_frames"))
    if frames:
        delay_ns += frames * system.instance(camera).step_ns
        sources.append(f"camera {frames} frame(s) of {system.instance(camera).step_ns / 1e6:g} ms")
    if system.algorithm == "jacobi":
        # a camera with frame delay delivers an earlier frame: no feedthrough then, whatever its description says
        ft = [n for n in _loop_instances(scenario, vc) if has_feedthrough(scenario.model_descriptions[n])
              and not (n == camera and frames)]
        if ft:
            jacobi_steps = len(ft)
            delay_ns += len(ft) * system.base_step_ns
            sources.append(f"Jacobi: {len(ft)} base step(s) through {', '.join(ft)}")
    timing = loop_timing(scenario)
    T = T_ns / NS_PER_S
    cam, ctl = instance_parameters(scenario, camera), instance_parameters(scenario, vc)
    kappa = float(cam["alpha"]) / float(ctl["alpha_hat0"])
    rotation = float(cam["theta"]) - float(ctl["theta_hat0"])
    lam = [float(ctl[f"lambda[{k}]"]) for k in (1, 2, 3)]
    reasons = _undecided_reasons(scenario, cam, ctl)
    notes = list(reasons)
    if abs(rotation) > 1e-12:
        # the planar pair's loop gain kappa Rz(rotation) diag(lambda1, lambda2): its eigenvalues are the loops
        planar = np.linalg.eigvals(kappa * geometry.rot_z(rotation)[:2, :2] @ np.diag(lam[:2]))
        groups = [(list(planar), [0, 1]), ([kappa * lam[2]], [2])]
        if lam[0] != lam[1]:
            notes.append("x1 and y1 are coupled by the rotation error: their max lambda scales both together")
    else:
        groups = [([kappa * lam[k]], [k]) for k in range(3)]
    drift = adaptation_drift(scenario, timing, [kappa * lam[0], kappa * lam[1], kappa * lam[2]]) \
        if not reasons else None
    axes: list[AxisAnalysis | None] = [None, None, None]
    for gains, idx in groups:
        scale = max_stable_scale(gains, timing)
        rho = max(radius(g, timing) for g in gains) ** (timing.controller_every / timing.period)
        for k in idx:
            pm = _phase_margin(timing, kappa * lam[k], math.degrees(rotation), jacobi_steps)
            rate = -math.log(rho) / T if rho > 0 else math.inf     # rho = 0: dead-beat
            axes[k] = AxisAnalysis(AXES[k], lam[k], scale * lam[k], scale, pm, rho, rate)
    for k, a in enumerate(axes):
        rise = None if drift is None else drift.rise[0 if k < 2 else 1]
        if not a.stable:
            a.verdict = "UNSTABLE"
        elif reasons or (rise is not None and 1.0 + rise >= a.gain_margin):
            a.verdict = "undecided"
        else:
            a.verdict = "stable"
    if drift is not None:
        rises = ", ".join(f"{'> 100' if r > 1.0 else f'{100 * r:.3g}'} % ({axes_of})"
                          for r, axes_of in zip(drift.rise, ("x1, y1", "d_I")))
        notes.append(f"law A, fixed target: from |e(0)| = {np.linalg.norm(drift.e0_px):.3g} px the adapting estimates "
                     f"raise the loop gain by up to {rises} (alpha_hat falls); an axis whose gain margin this reaches "
                     "is undecided" + ("" if math.isnan(drift.diverged_at_s) else
                                       f"; with that drift the loop diverges at about {drift.diverged_at_s:.3g} s"))
    return LoopAnalysis(scenario.name, vc, T, -(-delay_ns // T_ns), sources, delay_ns % T_ns == 0,
                        [a for a in axes if a is not None], timing, kappa, math.degrees(rotation), notes)


def _undecided_reasons(scenario: Scenario, cam: dict, ctl: dict) -> list[str]:
    """What puts the scenario outside the linear model (each makes a stable axis 'undecided')."""
    out = []
    roles = scenario.system.roles
    if roles.plant and int(_parameter(scenario, roles.plant, "mode")) != 0:
        out.append("the robot is dynamic: the model assumes an ideal velocity servo, so its limit is an upper bound")
    if roles.target and int(_parameter(scenario, roles.target, "shape")) != 0:
        out.append("the target moves: along it the estimates adapt at first order in e, which the model leaves out")
    if int(ctl["law"]) != 0:
        out.append("law B: the drift of its estimates is not estimated")
    if any(abs(float(cam[k]) - float(ctl[k])) > 1e-12 for k in ("t_c[1]", "t_c[2]", "t_c[3]", "d_x")):
        out.append("the controller's nominal t_c or d_x differ from the camera's: that Jacobian error is not modelled")
    return out
