/* Fixed-step integrators shared by the models (the model supplies only derivatives).
 *
 * Part of the shared FMI layer but free of FMI: a model includes it beside fmi_model.h when
 * its step integrates an ODE y' = f(t, y) over the communication step. */
#ifndef SOLVER_H
#define SOLVER_H

#include <stddef.h>

/* The largest state vector the solvers take (their scratch arrays live on the stack). */
#define SOLVER_MAX_STATES 32

/* dy = f(t, y) for the n states in y; `context` is the model's data, passed through. */
typedef void (*Derivatives)(const void *context, double t, const double y[], double dy[]);

/* Classic fourth-order Runge-Kutta in `steps` equal sub-steps of h / steps from t to t + h,
 * updating the n states y in place. Each element evaluates
 *   k1 = f(y), k2 = f(y + 0.5 dt k1), k3 = f(y + 0.5 dt k2), k4 = f(y + dt k3),
 *   y += dt / 6 (k1 + 2 k2 + 2 k3 + k4)
 * in exactly this operation order, so results do not depend on how a model wrote its states.
 * Returns 0, or 1 (doing nothing) when n > SOLVER_MAX_STATES or steps < 1. */
int rk4(Derivatives f, const void *context, double t, double h, int steps, double y[], size_t n);

#endif
