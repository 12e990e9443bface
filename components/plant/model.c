/* Plant: Bosch SR800 SCARA, docs/model.md section 1.
 *   x = l1 cos q1 + l2 cos(q1+q2),  y = l1 sin q1 + l2 sin(q1+q2),  z = h + q3
 *   dynamic mode:   M(q) q'' + C(q, q') q' = q'_ref   (RK4, n_sub sub-steps)
 *   kinematic mode: q' = q'_ref                        (exact for a held input) */
#include <math.h>
#include "fmi_model.h"
#include "solver.h"

/* q'' = M(q)^-1 (q'_ref - C(q, q') q') with X = [d12, a2, a3, m3, a1, d3]. */
static void acceleration(const ModelData *m, const double q[3], const double qd[3], double qdd[3])
{
    const double s = sin(q[1]), c = cos(q[1]);
    const double M11 = m->a1 + 2.0 * m->a2 * c, M12 = m->a3 + m->a2 * c, M22 = m->a3;
    const double C11 = m->d12 - m->a2 * s * qd[1], C12 = -m->a2 * s * (qd[0] + qd[1]);
    const double C21 = m->a2 * s * qd[0], C22 = m->d12;
    const double r1 = m->q_dot_ref[0] - (C11 * qd[0] + C12 * qd[1]);
    const double r2 = m->q_dot_ref[1] - (C21 * qd[0] + C22 * qd[1]);
    const double det = M11 * M22 - M12 * M12;
    qdd[0] = (M22 * r1 - M12 * r2) / det;
    qdd[1] = (M11 * r2 - M12 * r1) / det;
    qdd[2] = (m->q_dot_ref[2] - m->d3 * qd[2]) / m->m3;
}

static void forward_kinematics(ModelData *m)
{
    const double c1 = cos(m->q[0]), s1 = sin(m->q[0]);
    const double c12 = cos(m->q[0] + m->q[1]), s12 = sin(m->q[0] + m->q[1]);
    const double w1 = m->q_dot[0], w12 = m->q_dot[0] + m->q_dot[1];
    m->x[0] = m->l1 * c1 + m->l2 * c12;
    m->x[1] = m->l1 * s1 + m->l2 * s12;
    m->x[2] = m->h + m->q[2];
    m->x_dot[0] = -m->l1 * s1 * w1 - m->l2 * s12 * w12;
    m->x_dot[1] = m->l1 * c1 * w1 + m->l2 * c12 * w12;
    m->x_dot[2] = m->q_dot[2];
}

int model_initialize(ModelInstance *self, ModelData *m, double time)
{
    int i;
    (void)time;
    /* M is positive definite for every q2 only if a1 a3 - a3^2 - a2^2 > 0. */
    if (m->mode == PLANT_MODE_DYNAMIC && m->a1 * m->a3 - m->a3 * m->a3 - m->a2 * m->a2 <= 0.0) {
        model_error(self, "a1 = %g, a2 = %g, a3 = %g: the inertia matrix M(q) is not positive definite "
                          "(needs a1 a3 - a3^2 - a2^2 > 0)", m->a1, m->a2, m->a3);
        return 1;
    }
    for (i = 0; i < 3; i++) {
        m->q[i] = m->q0[i];
        m->q_dot[i] = 0.0;
    }
    if (m->mode == PLANT_MODE_DYNAMIC)
        model_event(self, "dynamic mode: RK4 in %d sub-steps per communication step", m->n_sub);
    else
        model_event(self, "kinematic mode: q' = q'_ref, exact over each step");
    return 0;
}

int model_outputs(ModelInstance *self, ModelData *m, double time)
{
    (void)self;
    (void)time;
    forward_kinematics(m);
    return 0;
}

/* The dynamic model as a first-order ODE in y = [q, q']: y' = [q', q'']. */
static void derivatives(const void *context, double t, const double y[6], double dy[6])
{
    int i;
    (void)t;
    for (i = 0; i < 3; i++) dy[i] = y[3 + i];
    acceleration(context, y, y + 3, dy + 3);
}

int model_step(ModelInstance *self, ModelData *m, double time, double h)
{
    double y[6];
    int i;
    if (m->mode == PLANT_MODE_KINEMATIC) {
        for (i = 0; i < 3; i++) {
            m->q_dot[i] = m->q_dot_ref[i];
            m->q[i] += h * m->q_dot_ref[i];
        }
        return 0;
    }
    for (i = 0; i < 3; i++) {
        y[i] = m->q[i];
        y[3 + i] = m->q_dot[i];
    }
    if (rk4(derivatives, m, time, h, m->n_sub, y, 6)) {
        model_error(self, "RK4 refused n_sub = %d sub-steps", m->n_sub);
        return 1;
    }
    for (i = 0; i < 3; i++) {
        m->q[i] = y[i];
        m->q_dot[i] = y[3 + i];
    }
    return 0;
}

/* No internal state beyond the FMI variables, whose bounds the layer checks. */
int model_check_state(ModelInstance *self, const ModelData *m)
{
    (void)self;
    (void)m;
    return 0;
}
