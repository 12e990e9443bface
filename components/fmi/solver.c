/* Fixed-step integrators: see solver.h. */
#include "solver.h"

int rk4(Derivatives f, const void *context, double t, double h, int steps, double y[], size_t n)
{
    double k1[SOLVER_MAX_STATES], k2[SOLVER_MAX_STATES], k3[SOLVER_MAX_STATES], k4[SOLVER_MAX_STATES];
    double tmp[SOLVER_MAX_STATES];
    const double dt = h / steps;
    size_t i;
    int s;
    if (n > SOLVER_MAX_STATES || steps < 1) return 1;
    for (s = 0; s < steps; s++) {
        const double ts = t + s * dt;
        f(context, ts, y, k1);
        for (i = 0; i < n; i++) tmp[i] = y[i] + 0.5 * dt * k1[i];
        f(context, ts + 0.5 * dt, tmp, k2);
        for (i = 0; i < n; i++) tmp[i] = y[i] + 0.5 * dt * k2[i];
        f(context, ts + 0.5 * dt, tmp, k3);
        for (i = 0; i < n; i++) tmp[i] = y[i] + dt * k3[i];
        f(context, ts + dt, tmp, k4);
        for (i = 0; i < n; i++) y[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    return 0;
}
