/* Target: desired world point, docs/model.md section 5.
 *   point:  x_d = centre
 *   spiral: x_d(t) = centre + [r cos(w_s t) cos(w_m t), r sin(w_s t) cos(w_m t), a_z sin(w_z t)] */
#include <math.h>
#include "fmi_model.h"

int model_initialize(ModelInstance *self, ModelData *m, double time)
{
    (void)self; (void)m; (void)time;
    return 0;
}

int model_outputs(ModelInstance *self, ModelData *m, double t)
{
    const double cs = cos(m->omega_spin * t), ss = sin(m->omega_spin * t);
    const double cm = cos(m->omega_mod * t), sm = sin(m->omega_mod * t);
    (void)self;
    if (m->shape == TARGET_SHAPE_POINT) {
        int i;
        for (i = 0; i < 3; i++) {
            m->x_d[i] = m->centre[i];
            m->x_d_dot[i] = 0.0;
        }
        return 0;
    }
    m->x_d[0] = m->centre[0] + m->radius * cs * cm;
    m->x_d[1] = m->centre[1] + m->radius * ss * cm;
    m->x_d[2] = m->centre[2] + m->z_amplitude * sin(m->omega_z * t);
    m->x_d_dot[0] = m->radius * (-m->omega_spin * ss * cm - m->omega_mod * cs * sm);
    m->x_d_dot[1] = m->radius * (m->omega_spin * cs * cm - m->omega_mod * ss * sm);
    m->x_d_dot[2] = m->z_amplitude * m->omega_z * cos(m->omega_z * t);
    return 0;
}

int model_step(ModelInstance *self, ModelData *m, double time, double h)
{
    (void)self; (void)m; (void)time; (void)h;
    return 0;
}

/* No internal state beyond the FMI variables, whose bounds the layer checks. */
int model_check_state(ModelInstance *self, const ModelData *m)
{
    (void)self;
    (void)m;
    return 0;
}
