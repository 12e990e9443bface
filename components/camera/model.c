/* Camera: fixed pinhole camera, docs/model.md section 2.
 *   [x1, y1] = alpha/Z [Rz(theta) R_ideal (p - t_c)]_(1:2) + o,   d_I = alpha d_x / Z,   Z = z_c - z
 *   s' = alpha Rz(theta) R_ideal w,
 *   w  = [x'/Z + (x - x_c) z'/Z^2,  y'/Z + (y - y_c) z'/Z^2,  -d_x z'/Z^2]
 * The frame captured at step k (from the input at step k) is delivered at step k + delay_frames;
 * before that the first frame is delivered. */
#include <limits.h>
#include <math.h>
#include "fmi_model.h"

static double uniform(unsigned long long *state)
{
    unsigned long long z = (*state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    z ^= z >> 31;
    return ((double)(z >> 11) + 0.5) / 9007199254740992.0; /* in (0, 1) */
}

static double gaussian(unsigned long long *state)
{
    const double u1 = uniform(state), u2 = uniform(state);
    return sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
}

static void draw_noise(ModelData *m)
{
    int i;
    for (i = 0; i < 3; i++) m->noise[i] = m->noise_std > 0.0 ? m->noise_std * gaussian(&m->rng) : 0.0;
}

/* The frame the camera captures now, from the current input point. */
static int capture(ModelInstance *self, ModelData *m, Frame *f)
{
    const double dx = m->p[0] - m->t_c[0], dy = m->p[1] - m->t_c[1], Z = m->t_c[2] - m->p[2];
    const double c = cos(m->theta), s = sin(m->theta);
    double u, v, w1, w2, w3;
    int i;
    m->depth = Z;
    if (!(Z > 0.0)) {
        model_error(self, "point p = (%g, %g, %g) m is not in front of the camera: depth Z = t_c[3] - p[3] = %g m <= 0",
                    m->p[0], m->p[1], m->p[2], Z);
        return 1;
    }
    /* R_ideal (p - t_c) = [-(y - y_c), -(x - x_c), Z] */
    u = -dy;
    v = -dx;
    f->s[0] = m->alpha / Z * (c * u - s * v) + m->o[0];
    f->s[1] = m->alpha / Z * (s * u + c * v) + m->o[1];
    f->s[2] = m->alpha * m->d_x / Z;
    w1 = m->p_dot[0] / Z + dx * m->p_dot[2] / (Z * Z);
    w2 = m->p_dot[1] / Z + dy * m->p_dot[2] / (Z * Z);
    w3 = -m->d_x * m->p_dot[2] / (Z * Z);
    /* R_ideal w = [-w2, -w1, -w3] */
    f->s_dot[0] = m->alpha * (c * -w2 - s * -w1);
    f->s_dot[1] = m->alpha * (s * -w2 + c * -w1);
    f->s_dot[2] = m->alpha * -w3;
    for (i = 0; i < 3; i++) f->s[i] += m->noise[i];
    return 0;
}

static const Frame *frame_at(const ModelData *m, long j)
{
    const long n = m->delay_frames + 1;
    return &m->line[((j % n) + n) % n];
}

int model_initialize(ModelInstance *self, ModelData *m, double time)
{
    (void)time;
    if (m->delay_frames > CAMERA_DELAY_FRAMES_MAX) {
        model_error(self, "delay_frames = %d exceeds the maximum %d", m->delay_frames, CAMERA_DELAY_FRAMES_MAX);
        return 1;
    }
    m->steps = 0;
    m->period = 0.0;
    m->clamping = m->was_clamping = 0;
    m->rng = (unsigned long long)m->seed * 0x2545F4914F6CDD1Dull + 1ull;
    draw_noise(m);
    return 0;
}

int model_outputs(ModelInstance *self, ModelData *m, double time)
{
    Frame now, delivered, previous;
    int i;
    (void)time;
    if (capture(self, m, &now)) return 1;
    if (m->steps == 0) {
        delivered = previous = now;
    } else {
        delivered = m->delay_frames == 0 ? now : *frame_at(m, m->steps - m->delay_frames);
        previous = *frame_at(m, m->steps - 1 - m->delay_frames);
    }
    for (i = 0; i < 3; i++) {
        m->s[i] = delivered.s[i];
        m->s_dot[i] = m->rate_mode == CAMERA_RATE_MODE_EXACT ? delivered.s_dot[i]
                      : (m->steps == 0 ? 0.0 : (delivered.s[i] - previous.s[i]) / m->period);
    }
    m->in_view = m->s[0] >= 0.0 && m->s[0] < m->width && m->s[1] >= 0.0 && m->s[1] < m->height;
    m->clamping = m->clip && !m->in_view;
    if (m->clip) {
        m->s[0] = fmin(fmax(m->s[0], 0.0), (double)m->width);
        m->s[1] = fmin(fmax(m->s[1], 0.0), (double)m->height);
    }
    return 0;
}

int model_step(ModelInstance *self, ModelData *m, double time, double h)
{
    Frame now;
    long j;
    if (m->steps == LONG_MAX) {
        model_error(self, "t = %.6g s: the frame counter is full (%ld frames)", time, m->steps);
        return 1;
    }
    if (m->clamping && !m->was_clamping)
        model_event(self, "t = %.6g s: the delivered point left the image; features clamped to its border", time);
    m->was_clamping = m->clamping;
    if (capture(self, m, &now)) return 1;
    if (m->steps == 0) {
        /* the camera has been looking at the first scene for as long as the delay line reaches back */
        for (j = 0; j <= m->delay_frames; j++) m->line[j] = now;
    } else {
        m->line[m->steps % (m->delay_frames + 1)] = now;
    }
    m->steps++;
    m->period = h;
    draw_noise(m);
    return 0;
}

/* delay_frames is within [0, CAMERA_DELAY_FRAMES_MAX] (the layer checks the table's bounds), so every
 * frame_at index and line[] write is in bounds; what is left are the counters and flags. */
int model_check_state(ModelInstance *self, const ModelData *m)
{
    if (m->steps < 0 || m->steps == LONG_MAX) {
        model_error(self, "steps = %ld frames captured: must be >= 0 and < %ld", m->steps, LONG_MAX);
        return 1;
    }
    if (!(m->period >= 0.0 && m->period < INFINITY) || (m->steps > 0 && m->period == 0.0)) {
        model_error(self, "frame period %g s after %ld frames: must be finite, and > 0 once a frame is captured",
                    m->period, m->steps);
        return 1;
    }
    if ((m->clamping != 0 && m->clamping != 1) || (m->was_clamping != 0 && m->was_clamping != 1)) {
        model_error(self, "clamping flags %d, %d: must be 0 or 1", m->clamping, m->was_clamping);
        return 1;
    }
    return 0;
}
