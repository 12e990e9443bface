/* Visual controller: adaptive image-based kinematic controller, docs/model.md section 3.
 *   e = s - s_d,   rho = s_d' - lambda e
 *   law A: phi_c = [[rho1, rho2, 0], [rho2, -rho1, 0], [0, 0, rho3]]
 *   law B: phi_c = [[rho1, y1',  0], [rho2, -x1',  0], [0, 0, rho3]]
 *   u_c = phi_c p_hat,   q'_d = (R_ideal J(q, t_c, d_x))^-1 u_c,   p_hat' = -gamma^-1 phi_c^T e
 * Without valid features (s_valid < 0.5) the law runs on the last valid ones; `missing` then keeps
 * that q'_d (continue), the last command from valid features (hold) or zero (stop); p_hat adapts
 * only on valid features. */
#include <limits.h>
#include <math.h>
#include "fmi_model.h"

/* R_ideal J(q) for the nominal kinematics and camera; returns det J. */
static double image_jacobian(const ModelData *m, double A[3][3])
{
    const double s1 = sin(m->q[0]), c1 = cos(m->q[0]);
    const double s12 = sin(m->q[0] + m->q[1]), c12 = cos(m->q[0] + m->q[1]);
    const double x = m->l1 * c1 + m->l2 * c12, y = m->l1 * s1 + m->l2 * s12, z = m->h + m->q[2];
    const double Z = m->t_c[2] - z;
    const double J[3][3] = {
        {(-m->l1 * s1 - m->l2 * s12) / Z, -m->l2 * s12 / Z, (x - m->t_c[0]) / (Z * Z)},
        {(m->l1 * c1 + m->l2 * c12) / Z, m->l2 * c12 / Z, (y - m->t_c[1]) / (Z * Z)},
        {0.0, 0.0, -m->d_x / (Z * Z)}};
    int j;
    /* R_ideal = [[0, -1, 0], [-1, 0, 0], [0, 0, -1]] */
    for (j = 0; j < 3; j++) {
        A[0][j] = -J[1][j];
        A[1][j] = -J[0][j];
        A[2][j] = -J[2][j];
    }
    return J[2][2] * (J[0][0] * J[1][1] - J[0][1] * J[1][0]);
}

static double det3(double a[3][3])
{
    return a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0]) +
           a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
}

/* x = a^-1 b by Cramer's rule (a is well conditioned here: |det J| >= det_min). */
static void solve3(double a[3][3], const double b[3], double x[3])
{
    const double d = det3(a);
    int k, i;
    for (k = 0; k < 3; k++) {
        double t[3][3];
        for (i = 0; i < 3; i++) {
            t[i][0] = k == 0 ? b[i] : a[i][0];
            t[i][1] = k == 1 ? b[i] : a[i][1];
            t[i][2] = k == 2 ? b[i] : a[i][2];
        }
        x[k] = det3(t) / d;
    }
}

/* Damped least squares x = A^T (A A^T + mu^2 I)^-1 b: bounded at the singularity. */
static void damped_solve(double a[3][3], const double b[3], double mu, double x[3])
{
    double g[3][3], y[3];
    int i, j, k;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) {
            g[i][j] = i == j ? mu * mu : 0.0;
            for (k = 0; k < 3; k++) g[i][j] += a[i][k] * a[j][k];
        }
    solve3(g, b, y);
    for (j = 0; j < 3; j++) x[j] = a[0][j] * y[0] + a[1][j] * y[1] + a[2][j] * y[2];
}

int model_initialize(ModelInstance *self, ModelData *m, double time)
{
    int i;
    (void)self;
    (void)time;
    m->p_hat[0] = cos(m->theta_hat0) / m->alpha_hat0;
    m->p_hat[1] = sin(m->theta_hat0) / m->alpha_hat0;
    m->p_hat[2] = 1.0 / m->alpha_hat0;
    m->was_singular = 0;
    m->has_last = 0;
    m->missing_before = 0;
    for (i = 0; i < 3; i++) m->last_s[i] = m->last_s_dot[i] = m->last_q_dot_d[i] = 0.0;
    return 0;
}

int model_outputs(ModelInstance *self, ModelData *m, double time)
{
    double A[3][3], det;
    const int valid = m->s_valid >= 0.5;
    /* before any valid features there is nothing better than what arrives */
    const double *s = valid || !m->has_last ? m->s : m->last_s;
    const double *s_dot = valid || !m->has_last ? m->s_dot : m->last_s_dot;
    int i, j;
    (void)self;
    (void)time;
    m->features_valid = valid;
    m->missing_steps = valid ? 0 : (m->missing_before < INT_MAX ? m->missing_before + 1 : INT_MAX);
    for (i = 0; i < 3; i++) {
        m->e[i] = s[i] - m->s_d[i];
        m->rho[i] = m->s_d_dot[i] - m->lambda[i] * m->e[i];
    }
    m->phi[0][0] = m->rho[0];
    m->phi[1][0] = m->rho[1];
    if (m->law == VISUAL_CONTROLLER_LAW_A) {
        m->phi[0][1] = m->rho[1];
        m->phi[1][1] = -m->rho[0];
    } else {
        m->phi[0][1] = s_dot[1];
        m->phi[1][1] = -s_dot[0];
    }
    m->phi[0][2] = m->phi[1][2] = m->phi[2][0] = m->phi[2][1] = 0.0;
    m->phi[2][2] = m->rho[2];
    for (i = 0; i < 3; i++) {
        m->u_c[i] = 0.0;
        for (j = 0; j < 3; j++) m->u_c[i] += m->phi[i][j] * m->p_hat[j];
    }
    det = image_jacobian(m, A);
    m->abs_det_J = fabs(det);
    m->singular = m->abs_det_J < m->det_min;
    if (m->singular)
        damped_solve(A, m->u_c, m->damping, m->q_dot_d);
    else
        solve3(A, m->u_c, m->q_dot_d);
    if (!valid && m->missing != VISUAL_CONTROLLER_MISSING_CONTINUE)
        for (i = 0; i < 3; i++) m->q_dot_d[i] = m->missing == VISUAL_CONTROLLER_MISSING_HOLD ? m->last_q_dot_d[i] : 0.0;
    m->theta_hat = atan2(m->p_hat[1], m->p_hat[0]);
    m->alpha_hat = 1.0 / m->p_hat[2];
    return 0;
}

int model_step(ModelInstance *self, ModelData *m, double time, double h)
{
    int i;
    if (m->singular && !m->was_singular)
        model_warning(self, "t = %.6g s: |det J| = %g < det_min = %g (q2 = %g rad): damped solve in use",
                      time, m->abs_det_J, m->det_min, m->q[1]);
    m->was_singular = m->singular;
    m->missing_before = m->missing_steps;
    if (!m->features_valid) return 0;   /* no new measurement: nothing to learn from */
    for (i = 0; i < 3; i++) {
        m->last_s[i] = m->s[i];
        m->last_s_dot[i] = m->s_dot[i];
        m->last_q_dot_d[i] = m->q_dot_d[i];
    }
    m->has_last = 1;
    /* forward Euler on p_hat' = -gamma^-1 phi_c^T e */
    for (i = 0; i < 3; i++) {
        const double g = m->phi[0][i] * m->e[0] + m->phi[1][i] * m->e[1] + m->phi[2][i] * m->e[2];
        m->p_hat[i] -= h * g / m->gamma[i];
    }
    return 0;
}

/* phi and the kept features are any finite numbers; the flags and counters have fixed ranges. */
int model_check_state(ModelInstance *self, const ModelData *m)
{
    int i;
    if ((m->was_singular != 0 && m->was_singular != 1) || (m->has_last != 0 && m->has_last != 1)) {
        model_error(self, "was_singular = %d, has_last = %d: must be 0 or 1", m->was_singular, m->has_last);
        return 1;
    }
    if (m->missing_before < 0 || m->missing_steps < 0) {
        model_error(self, "missing_before = %d, missing_steps = %d steps: must be >= 0", m->missing_before,
                    m->missing_steps);
        return 1;
    }
    for (i = 0; i < 3; i++)
        if (!isfinite(m->last_s[i]) || !isfinite(m->last_s_dot[i]) || !isfinite(m->last_q_dot_d[i])) {
            model_error(self, "kept features %g px, %g px/s or command %g (%d): must be finite", m->last_s[i],
                        m->last_s_dot[i], m->last_q_dot_d[i], i);
            return 1;
        }
    return 0;
}
