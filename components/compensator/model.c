/* Compensator: adaptive dynamic compensator, docs/model.md section 4.
 *   q''_d = (q'_d - w) / tau_f,           w' = (q'_d - w) / tau_f,   w(0) = q'_d(0)
 *   q'~   = q' - q'_d,                    nu = q''_d - K q'~
 *   q'_ref = Phi(q, q', v = q'_d, a = nu) X_hat     (= M_hat nu + C_hat q'_d)
 *   X_hat' = -gamma_dyn^-1 Phi^T q'~ */
#include <math.h>
#include "fmi_model.h"

/* Columns in X order [d12, a2, a3, m3, a1, d3]: M(q) a + C(q, q') v = Phi X. */
static void regressor(const double q[3], const double qd[3], const double v[3], const double a[3],
                      double Phi[3][6])
{
    const double s = sin(q[1]), c = cos(q[1]);
    int i, j;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 6; j++) Phi[i][j] = 0.0;
    Phi[0][0] = v[0];
    Phi[1][0] = v[1];
    Phi[0][1] = 2.0 * c * a[0] + c * a[1] - s * (qd[1] * v[0] + (qd[0] + qd[1]) * v[1]);
    Phi[1][1] = c * a[0] + s * qd[0] * v[0];
    Phi[0][2] = a[1];
    Phi[1][2] = a[0] + a[1];
    Phi[2][3] = a[2];
    Phi[0][4] = a[0];
    Phi[2][5] = v[2];
}

int model_initialize(ModelInstance *self, ModelData *m, double time)
{
    int i;
    (void)self;
    (void)time;
    for (i = 0; i < 6; i++) m->X_hat[i] = m->X_hat0[i];
    for (i = 0; i < 3; i++) m->w[i] = 0.0;
    m->started = 0;
    return 0;
}

int model_outputs(ModelInstance *self, ModelData *m, double time)
{
    int i, j;
    (void)self;
    (void)time;
    for (i = 0; i < 3; i++) {
        if (!m->started) m->w[i] = m->q_dot_d[i];
        m->q_ddot_d[i] = (m->q_dot_d[i] - m->w[i]) / m->tau_f;
        m->q_dot_err[i] = m->q_dot[i] - m->q_dot_d[i];
        m->nu[i] = m->q_ddot_d[i] - m->K[i] * m->q_dot_err[i];
    }
    regressor(m->q, m->q_dot, m->q_dot_d, m->nu, m->Phi);
    for (i = 0; i < 3; i++) {
        m->q_dot_ref[i] = 0.0;
        for (j = 0; j < 6; j++) m->q_dot_ref[i] += m->Phi[i][j] * m->X_hat[j];
    }
    return 0;
}

int model_step(ModelInstance *self, ModelData *m, double time, double h)
{
    int i;
    (void)self;
    (void)time;
    /* forward Euler on X_hat and w, from the values at the start of the step */
    for (i = 0; i < 6; i++) {
        const double g = m->Phi[0][i] * m->q_dot_err[0] + m->Phi[1][i] * m->q_dot_err[1] +
                         m->Phi[2][i] * m->q_dot_err[2];
        m->X_hat[i] -= h * m->gamma_dyn_inv[i] * g;
    }
    for (i = 0; i < 3; i++) m->w[i] += h * (m->q_dot_d[i] - m->w[i]) / m->tau_f;
    m->started = 1;
    return 0;
}

/* w and Phi are any numbers; only the start flag has a fixed range. */
int model_check_state(ModelInstance *self, const ModelData *m)
{
    if (m->started != 0 && m->started != 1) {
        model_error(self, "started = %d: must be 0 or 1", m->started);
        return 1;
    }
    return 0;
}
