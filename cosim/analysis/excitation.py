"""Excitation of the compensator's regressor along a logged run, and the adaptation rates it allows.

The compensator (docs/model.md section 4) adapts X_hat' = -gamma_dyn^-1 Phi^T q'~ with the regressor
Phi = Phi(q, q', q'_d, nu) of section 1.1. Whether X_hat can reach X depends on how the run excites
Phi: over a window [t0, t1] the Gram matrix

    G = integral of Phi^T Phi dt

has a null space (directions of X~ = X_hat - X the window cannot see) where it is singular, and slow
directions where it is ill-conditioned. Here Phi is taken in relative units, Phi diag(X), so that the
directions are relative parameter errors X~_i / X_i and the singular values compare across parameters.

The averaged (slow-adaptation) model of the law gives the rates. The velocity error obeys
M q'~' + (K M + C) q'~ = Phi X~ exactly (the plant minus the command); if X~ moves slowly against
the velocity loop (rate K), q'~ ~ (K M + C)^-1 Phi X~, so X~' ~ -gamma_dyn^-1 A X~ with

    A = mean over the window of Phi^T (K M + C)^-1 Phi

whose eigenvalues (times gamma_dyn^-1) are the rates (1/s) at which the error's directions decay.
Everything is computed from the compensator's own logged channel (its inputs q, q', q'_d, and nu,
q''_d, q'~, X_hat) and the plant's true X recorded in the log.

Report and figures: python -m cosim.analysis.excitation_report LOG [LOG ...] [--window S] [--figures DIR]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LogError
from ..record.reader import Log
from ..roles import ROBOT_PARAMETERS

__all__ = ["CompensatorSeries", "Excitation", "regressor", "inertia", "coriolis", "gram",
           "adaptation_matrix", "excitation_windows", "residual", "residual_ratio", "window_change", "lyapunov_parts"]


def _rows(x) -> np.ndarray:
    return np.atleast_2d(np.asarray(x, dtype=float))


def regressor(q, q_dot, v, a) -> np.ndarray:
    """Phi (n, 3, 6) with M(q) a + C(q, q') v = Phi X, per row of q (rad, rad, m), q_dot, v (/s), a (/s^2)."""
    q, q_dot, v, a = (_rows(x) for x in (q, q_dot, v, a))
    s, c = np.sin(q[:, 1]), np.cos(q[:, 1])
    d1, d2 = q_dot[:, 0], q_dot[:, 1]
    z = np.zeros(len(q))
    # columns in X order: d12, a2, a3, m3, a1, d3 (docs/model.md section 1.1)
    row1 = [v[:, 0], 2 * c * a[:, 0] + c * a[:, 1] - s * (d2 * v[:, 0] + (d1 + d2) * v[:, 1]), a[:, 1], z, a[:, 0], z]
    row2 = [v[:, 1], c * a[:, 0] + s * d1 * v[:, 0], a[:, 0] + a[:, 1], z, z, z]
    row3 = [z, z, z, a[:, 2], z, v[:, 2]]
    return np.stack([np.stack(row1, -1), np.stack(row2, -1), np.stack(row3, -1)], axis=1)


def inertia(q, X) -> np.ndarray:
    """M(q) (n, 3, 3), entries in s (velocity-input model), for X = [d12, a2, a3, m3, a1, d3]."""
    d12, a2, a3, m3, a1, d3 = X
    c = np.cos(_rows(q)[:, 1])
    M = np.zeros((len(c), 3, 3))
    M[:, 0, 0] = a1 + 2 * a2 * c
    M[:, 0, 1] = M[:, 1, 0] = a3 + a2 * c
    M[:, 1, 1] = a3
    M[:, 2, 2] = m3
    return M


def coriolis(q, q_dot, X) -> np.ndarray:
    """C(q, q') (n, 3, 3), dimensionless, for X = [d12, a2, a3, m3, a1, d3]."""
    d12, a2, a3, m3, a1, d3 = X
    s = np.sin(_rows(q)[:, 1])
    qd = _rows(q_dot)
    C = np.zeros((len(s), 3, 3))
    C[:, 0, 0] = d12 - a2 * s * qd[:, 1]
    C[:, 0, 1] = -a2 * s * (qd[:, 0] + qd[:, 1])
    C[:, 1, 0] = a2 * s * qd[:, 0]
    C[:, 1, 1] = d12
    C[:, 2, 2] = d3
    return C


def gram(phi: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """The sum of phi_k^T phi_k dt_k (6 x 6): the Gram matrix of the regressor over the samples."""
    return np.einsum("kij,kil,k->jl", phi, phi, dt)


@dataclass(frozen=True)
class CompensatorSeries:
    """A compensator's logged signals per communication point, with the truth and gains they need."""

    t: np.ndarray              # s, (n,)
    q: np.ndarray              # rad, rad, m (n, 3)
    q_dot: np.ndarray          # rad/s, rad/s, m/s
    q_dot_d: np.ndarray        # the visual controller's desired joint velocity, as the compensator received it
    q_ddot_d: np.ndarray       # its filtered derivative, /s^2
    nu: np.ndarray             # q''_d - K q'~, /s^2
    q_dot_err: np.ndarray      # q' - q'_d, /s
    X_hat: np.ndarray          # (n, 6)
    X: np.ndarray              # the plant's true parameters (6,)
    K: np.ndarray              # 1/s (3,)
    gamma_dyn_inv: np.ndarray  # (6,)

    @classmethod
    def from_log(cls, log: Log) -> "CompensatorSeries":
        comp, plant = log.roles.compensator, log.roles.plant
        ch = log.channel(comp) if comp else None
        if ch is None or not len(ch) or plant is None:
            raise LogError(f"{log.path}: no compensator messages, or no plant, in the log")
        p = log.parameters(comp)
        return cls(t=ch.times_ns.astype(float) / 1e9,
                   **{k: ch.array(k) for k in ("q", "q_dot", "q_dot_d", "q_ddot_d", "nu", "q_dot_err", "X_hat")},
                   X=np.array([float(log.parameter(plant, k)) for k in ROBOT_PARAMETERS]),
                   K=np.array([float(p[f"K[{i}]"]) for i in (1, 2, 3)]),
                   gamma_dyn_inv=np.array([float(p[f"gamma_dyn_inv[{i}]"]) for i in range(1, 7)]))

    def dt(self) -> np.ndarray:
        """Each sample's share of time (s): the step to the next sample (the last repeats the one before)."""
        d = np.diff(self.t)
        return np.append(d, d[-1] if len(d) else 0.0)

    def phi(self, kind: str = "law") -> np.ndarray:
        """The regressor per sample: "law" as the adaptation uses it (a = nu), "path" the desired motion's (q''_d)."""
        a = {"law": self.nu, "path": self.q_ddot_d}[kind]
        return regressor(self.q, self.q_dot, self.q_dot_d, a)


def adaptation_matrix(series: CompensatorSeries, sel: np.ndarray) -> np.ndarray:
    """gamma_dyn^-1 times the window's mean of Phi^T (K M + C)^-1 Phi (1/s): X~' ~ -this X~ (averaged)."""
    phi = series.phi("law")[sel]
    dt = series.dt()[sel]
    X = series.X
    loop = series.K[None, :, None] * inertia(series.q[sel], X) + coriolis(series.q[sel], series.q_dot[sel], X)
    w_phi = np.linalg.solve(loop, phi)                                  # (K M + C)^-1 Phi, per sample
    mean = np.einsum("kij,kil,k->jl", phi, w_phi, dt) / dt.sum()
    return series.gamma_dyn_inv[:, None] * mean


@dataclass(frozen=True)
class Excitation:
    """One window's excitation: relative Gram singular values (descending) and directions, rates."""

    t0: float
    t1: float
    singular: np.ndarray        # sqrt of the eigenvalues of the relative Gram, rad/s * s^0.5, descending
    directions: np.ndarray      # (6, 6), column j: unit relative-error direction of singular[j]
    rates: np.ndarray           # 1/s, the averaged law's decay rates (real parts), descending

    @property
    def condition(self) -> float:
        """Largest over smallest singular value (inf: a null space)."""
        return float(self.singular[0] / self.singular[-1]) if self.singular[-1] > 0 else float("inf")


def excitation_windows(series: CompensatorSeries, window_s: float, kind: str = "path") -> list[Excitation]:
    """The excitation of consecutive windows of window_s seconds from the start (the last may be shorter)."""
    edges = np.arange(series.t[0], series.t[-1], window_s)
    phi_rel = series.phi(kind) * series.X[None, None, :]
    dt = series.dt()
    out = []
    for t0 in edges:
        sel = (series.t >= t0 - 1e-12) & (series.t < t0 + window_s - 1e-12)
        if sel.sum() < 2:
            continue
        w, V = np.linalg.eigh(gram(phi_rel[sel], dt[sel]))
        order = np.argsort(w)[::-1]
        rates = np.sort(np.linalg.eigvals(adaptation_matrix(series, sel)).real)[::-1]
        out.append(Excitation(float(t0), float(min(t0 + window_s, series.t[-1])),
                              np.sqrt(np.clip(w[order], 0.0, None)), V[:, order], rates))
    return out


def residual(series: CompensatorSeries, kind: str = "path") -> tuple[np.ndarray, np.ndarray]:
    """|Phi X~| and |Phi X| per sample (/s): how much of the dynamics the estimate still gets wrong along the path."""
    phi = series.phi(kind)
    return (np.linalg.norm(np.einsum("kij,kj->ki", phi, series.X_hat - series.X), axis=1),
            np.linalg.norm(phi @ series.X, axis=1))


def residual_ratio(series: CompensatorSeries, window: "Excitation") -> float:
    """rms |Phi X~| over rms |Phi X| in the window (0: the estimate is right along the path, 1: as wrong as X = 0)."""
    miss, full = residual(series)
    sel = (series.t >= window.t0 - 1e-12) & (series.t < window.t1 + 1e-12)
    return float(np.sqrt(np.mean(miss[sel] ** 2) / max(np.mean(full[sel] ** 2), 1e-300)))


def window_change(series: CompensatorSeries, window: "Excitation") -> tuple[np.ndarray, np.ndarray]:
    """The change of X_hat / X over the window: as measured, and as the averaged law predicts it
    (-A times the window's mean X~, times its length), for checking the averaged model against the run."""
    sel = (series.t >= window.t0 - 1e-12) & (series.t < window.t1 + 1e-12)
    rows = np.flatnonzero(sel)
    err = series.X_hat - series.X
    measured = (err[rows[-1]] - err[rows[0]]) / series.X
    span = series.t[rows[-1]] - series.t[rows[0]]
    predicted = -(adaptation_matrix(series, sel) @ err[sel].mean(axis=0)) * span / series.X
    return measured, predicted


def lyapunov_parts(series: CompensatorSeries) -> tuple[np.ndarray, np.ndarray]:
    """The two terms of V = 1/2 q'~^T M q'~ + 1/2 X~^T gamma_dyn X~ per sample (needs every gamma_dyn_inv > 0)."""
    if not (series.gamma_dyn_inv > 0).all():
        raise ValueError("the Lyapunov function needs gamma_dyn_inv > 0 for every parameter")
    M = inertia(series.q, series.X)
    kinetic = 0.5 * np.einsum("ki,kij,kj->k", series.q_dot_err, M, series.q_dot_err)
    err = series.X_hat - series.X
    return kinetic, 0.5 * np.sum(err ** 2 / series.gamma_dyn_inv, axis=1)
