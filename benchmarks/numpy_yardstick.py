"""The yardstick: tracking-compensated's sampled system (docs/model.md section 6) as one NumPy loop.

    PYTHONPATH=. python benchmarks/numpy_yardstick.py [--stop 1]

What a careful Python programmer would write without FMUs or a master: every component at its
1 ms step, Gauss-Seidel order (target, target camera, plant, camera, visual controller law A,
compensator), plant RK4 with n_sub sub-steps, forward Euler on the adaptive states. The equations
are tests/oracle.py's (imported by path, not copied), so the loop is NumPy calls on 3-vectors and
3x3 matrices: its cost is NumPy's per-call overhead, which is what "faster than NumPy" measures.

Parameters come from the scenario (`Scenario.parameters` over the model descriptions' start
values), so the yardstick runs the very numbers the FMUs get. tests/test_yardstick.py checks
its trajectory against a co-simulation log of the same scenario.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_ORACLE = Path(__file__).resolve().parent.parent / "tests" / "oracle.py"


def _load_oracle():
    spec = importlib.util.spec_from_file_location("scara_cosim_oracle", _ORACLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


o = _load_oracle()


def instance_parameters(scenario, name: str) -> dict:
    """{parameter: value} of one instance: model-description start values, then the scenario's;
    arrays "v[1]".."v[n]" gathered into numpy arrays under "v"."""
    md = scenario.model_descriptions[name]
    flat = {}
    for v in md.modelVariables:
        if v.causality == "parameter" and v.start is not None:
            flat[v.name] = float(v.start) if v.type != "Boolean" else (str(v.start).lower() == "true")
    flat.update(scenario.parameters.get(name, {}))
    out, arrays = {}, {}
    for key, value in flat.items():
        if "[" in key:
            base, index = key[:-1].split("[")
            arrays.setdefault(base, {})[int(index)] = float(value)
        else:
            out[key] = value
    for base, items in arrays.items():
        out[base] = np.array([items[i] for i in sorted(items)])
    return out


@dataclass
class Trajectory:
    t: np.ndarray         # (n,) s, the communication points t_k = k h
    q: np.ndarray         # (n, 3) plant q at t_k (rad, rad, m)
    e: np.ndarray         # (n, 3) controller e at t_k (px)
    p_hat: np.ndarray     # (n, 3) controller p_hat at t_k (1/px)
    wall_s: float         # wall time of the loop alone


def setup(scenario) -> dict:
    """Everything the loop needs, checked against what the yardstick implements."""
    names = [i.name for i in scenario.system.instances]
    expected = ["target", "target_camera", "plant", "camera", "visual_controller", "compensator"]
    if sorted(names) != sorted(expected):
        raise ValueError(f"the yardstick is tracking-compensated's loop; instances here: {names}")
    steps = {i.name: i.step_ns for i in scenario.system.instances}
    if len(set(steps.values())) != 1:
        raise ValueError(f"the yardstick steps every instance at one rate; steps here (ns): {steps}")
    P = {n: instance_parameters(scenario, n) for n in expected}
    tgt, cam, tcam, pl, vc, comp = (P[n] for n in ("target", "camera", "target_camera", "plant",
                                                   "visual_controller", "compensator"))
    # what the yardstick leaves out must be off in the scenario
    assert int(tgt["shape"]) == 1, "spiral target only"
    for c in (cam, tcam):
        assert int(c["delay_frames"]) == 0 and float(c["noise_std"]) == 0.0 and int(c["rate_mode"]) == 0 \
            and not c["clip"], "ideal camera only (no delay, noise, clipping; exact rate)"
    assert int(pl["mode"]) == 1, "dynamic plant only"
    assert int(vc["law"]) == 0, "law A only"
    spiral_defaults = dict(centre=np.array([0.540, -0.046, 0.423]), radius=0.15, omega_spin=24.0,
                           omega_mod=1.0, z_amplitude=0.1, omega_z=1.0)
    for k, v in spiral_defaults.items():
        assert np.allclose(tgt[k], v, rtol=0, atol=0), f"target {k}: oracle.spiral has the default only"
    for c in (cam, tcam, vc):
        assert np.array_equal(c["t_c"], np.array(o.T_C)) and c["d_x"] == o.D_X
    return dict(P=P, h=next(iter(steps.values())) * 1e-9)


def run(scenario, stop_time: float | None = None) -> Trajectory:
    """Step the closed loop from 0 to stop_time (default: the scenario's) at the instances' step."""
    cfg = setup(scenario)
    h = cfg["h"]
    P = cfg["P"]
    cam, tcam, pl, vc, comp = (P[n] for n in ("camera", "target_camera", "plant", "visual_controller",
                                              "compensator"))
    stop = scenario.system.stop_ns * 1e-9 if stop_time is None else float(stop_time)
    n = int(round(stop / h))
    X = np.array([pl[k] for k in ("d12", "a2", "a3", "m3", "a1", "d3")])
    n_sub = int(pl["n_sub"])
    l1, l2, hh = pl["l1"], pl["l2"], pl["h"]
    lam, gamma = vc["lambda"], vc["gamma"]
    K, tau_f, g_inv = comp["K"], comp["tau_f"], comp["gamma_dyn_inv"]
    cam_args = dict(theta=cam["theta"], alpha=cam["alpha"], t_c=cam["t_c"], d_x=cam["d_x"])
    tcam_args = dict(theta=tcam["theta"], alpha=tcam["alpha"], t_c=tcam["t_c"], d_x=tcam["d_x"])

    q = pl["q0"].copy()
    q_dot = np.zeros(3)
    p_hat = o.true_p(vc["theta_hat0"], vc["alpha_hat0"])
    X_hat = comp["X_hat0"].copy()
    w = None
    T, Q, E, PH = np.empty(n + 1), np.empty((n + 1, 3)), np.empty((n + 1, 3)), np.empty((n + 1, 3))
    start = time.perf_counter()
    for k in range(n + 1):
        t = k * h
        x_d, x_d_dot = o.spiral(t)                                          # target
        s_d = o.project(x_d, o=tcam["o"], **tcam_args)                      # target camera
        s_d_dot = o.project_rate(x_d, x_d_dot, **tcam_args)
        x = o.fk(q, l1, l2, hh)                                             # plant outputs (state)
        x_dot = o.fk_rate(q, q_dot, l1, l2, hh)
        s = o.project(x, o=cam["o"], **cam_args)                            # camera
        s_dot = o.project_rate(x, x_dot, **cam_args)
        out = o.vc_output(s, s_dot, s_d, s_d_dot, q, p_hat, lam, "A",       # visual controller
                          t_c=vc["t_c"], d_x=vc["d_x"], l1=vc["l1"], l2=vc["l2"], h=vc["h"])
        if abs(out["det_J"]) < vc["det_min"]:
            raise RuntimeError(f"t = {t:g} s: |det J| < det_min, the damped solve is not in the yardstick")
        q_dot_d = out["q_dot_d"]
        if w is None:
            w = q_dot_d.copy()                                              # w(0) = q'_d(0)
        q_dot_ref = o.compensator_output(q_dot_d, q, q_dot, w, X_hat, K, tau_f)["q_dot_ref"]
        T[k], Q[k], E[k], PH[k] = t, q, out["e"], p_hat
        if k == n:
            break
        # every instance steps from t to t + h
        p_hat = p_hat + h * o.vc_adapt_rate(out["phi"], out["e"], gamma)
        w, X_hat = o.compensator_step(q_dot_d, q, q_dot, w, X_hat, K, tau_f, g_inv, h)
        q, q_dot = o.plant_step_rk4(q, q_dot, q_dot_ref, X, h, n_sub)
    wall = time.perf_counter() - start
    return Trajectory(T, Q, E, PH, wall)


def main() -> None:
    from cosim.system.scenario import load_scenario
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stop", type=float, default=1.0, help="simulated seconds")
    args = p.parse_args()
    scenario = load_scenario("tracking-compensated", [f"stop_time={args.stop}"])
    traj = run(scenario, args.stop)
    ticks = len(traj.t) - 1
    print(f"numpy yardstick, tracking-compensated, {args.stop} s: {traj.wall_s:.3f} s, "
          f"{1e6 * traj.wall_s / ticks:.0f} us/tick; final |e| = {np.linalg.norm(traj.e[-1]):.4g} px")


if __name__ == "__main__":
    main()
