/* Camera: fixed pinhole camera, docs/model.md section 2; as a sensor, section 2.1.
 *   [x1, y1] = alpha/Z [Rz(theta) R_ideal (p - t_c)]_(1:2) + o,   d_I = alpha d_x / Z,   Z = z_c - z
 *   s' = alpha Rz(theta) R_ideal w,
 *   w  = [x'/Z + (x - x_c) z'/Z^2,  y'/Z + (y - y_c) z'/Z^2,  -d_x z'/Z^2]
 *   second mark: [x1 + d_I sin(theta), y1 - d_I cos(theta)]  (d_x further along the robot's x axis)
 * The frame captured at step k (from the input at step k) is delivered at step k + delay_frames;
 * before that the first frame is delivered. A captured frame may be lost (drop burst), hidden
 * (occlusion window), out of view (a mark outside the image) or an outlier; a frame that is not
 * measured delivers the last measured one (unmeasured = hold) or its own values (flag), s_valid = 0. */
#include <limits.h>
#include <math.h>
#include "fmi_model.h"

#define TWO_PI 6.283185307179586

/* splitmix64: one draw in (0, 1) with 53 random bits. */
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
    return sqrt(-2.0 * log(u1)) * cos(TWO_PI * u2);
}

static void draw_noise(ModelData *m)
{
    int i;
    for (i = 0; i < 3; i++) m->noise[i] = m->noise_std > 0.0 ? m->noise_std * gaussian(&m->rng) : 0.0;
}

/* Three draws per frame whatever the probabilities, so that a frame's fate depends on the seed and
 * its index alone: a scenario that changes one probability keeps every other draw. */
static void draw_faults(ModelData *m)
{
    int i;
    for (i = 0; i < 3; i++) m->fault_u[i] = uniform(&m->fault_rng);
}

static int in_image(const ModelData *m, double x, double y)
{
    return x >= 0.0 && x < m->width && y >= 0.0 && y < m->height;
}

static int occluded(const ModelData *m, double time)
{
    int k;
    for (k = 0; k < 4; k++)
        if (m->occlusion_start[k] <= time && time < m->occlusion_end[k]) return 1;
    return 0;
}

/* Is a frame with these status bits a measurement? An outlier is: the camera cannot tell. */
static int measured(const ModelData *m, int status)
{
    if (status & (FRAME_DROPPED | FRAME_HIDDEN)) return 0;
    return !(status & FRAME_OUT_OF_VIEW) || m->field_of_view == CAMERA_FIELD_OF_VIEW_UNBOUNDED;
}

/* The frame the camera captures now, from the current input point and the current draws. */
static int capture(ModelInstance *self, ModelData *m, double time, Frame *f)
{
    const double dx = m->p[0] - m->t_c[0], dy = m->p[1] - m->t_c[1], Z = m->t_c[2] - m->p[2];
    const double c = cos(m->theta), s = sin(m->theta);
    double u, v, w1, w2, w3;
    int i;
    m->depth = Z;
    f->status = 0;
    if (!(Z > 0.0)) {
        if (m->field_of_view == CAMERA_FIELD_OF_VIEW_UNBOUNDED) {
            model_error(self, "point p = (%g, %g, %g) m is not in front of the camera: depth Z = t_c[3] - p[3] = %g m <= 0",
                        m->p[0], m->p[1], m->p[2], Z);
            return 1;
        }
        for (i = 0; i < 3; i++) f->s[i] = f->s_dot[i] = 0.0;   /* no projection exists: nothing seen */
        f->status = FRAME_OUT_OF_VIEW;
    } else {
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
        if (!in_image(m, f->s[0], f->s[1]) || !in_image(m, f->s[0] + f->s[2] * s, f->s[1] - f->s[2] * c))
            f->status |= FRAME_OUT_OF_VIEW;
    }
    if (occluded(m, time)) f->status |= FRAME_HIDDEN;
    if (m->drop_left > 0 || m->fault_u[0] < m->drop_probability) f->status |= FRAME_DROPPED;
    if (measured(m, f->status) && m->fault_u[1] < m->outlier_probability) {
        f->status |= FRAME_OUTLIER;
        f->s[0] += m->outlier_px * cos(TWO_PI * m->fault_u[2]);
        f->s[1] += m->outlier_px * sin(TWO_PI * m->fault_u[2]);
    }
    return 0;
}

static const Frame *frame_at(const ModelData *m, long j)
{
    const long n = m->delay_frames + 1;
    return &m->line[((j % n) + n) % n];
}

/* The frame due now (`due`, captured delay_frames steps ago) and the frame whose features are
 * delivered (`shown`: the due one, or the last measured one when the due one is not measured and
 * unmeasured = hold). `now` is the frame captured at this step. */
static int due_frames(ModelInstance *self, ModelData *m, double time, Frame *now, Frame *due, Frame *shown)
{
    if (capture(self, m, time, now)) return 1;
    *due = m->steps == 0 || m->delay_frames == 0 ? *now : *frame_at(m, m->steps - m->delay_frames);
    *shown = !measured(m, due->status) && m->unmeasured == CAMERA_UNMEASURED_HOLD && m->has_held ? m->held : *due;
    return 0;
}

int model_initialize(ModelInstance *self, ModelData *m, double time)
{
    int i;
    (void)time;
    if (m->delay_frames > CAMERA_DELAY_FRAMES_MAX) {
        model_error(self, "delay_frames = %d exceeds the maximum %d", m->delay_frames, CAMERA_DELAY_FRAMES_MAX);
        return 1;
    }
    m->steps = 0;
    m->period = 0.0;
    m->clamping = m->was_clamping = 0;
    m->was_valid = 1;
    m->drop_left = 0;
    m->has_held = 0;
    m->held.status = 0;
    for (i = 0; i < 3; i++) m->last_s[i] = m->held.s[i] = m->held.s_dot[i] = 0.0;
    m->rng = (unsigned long long)m->seed * 0x2545F4914F6CDD1Dull + 1ull;
    m->fault_rng = m->rng ^ 0x6A09E667F3BCC909ull;
    draw_noise(m);
    draw_faults(m);
    return 0;
}

int model_outputs(ModelInstance *self, ModelData *m, double time)
{
    Frame now, due, shown;
    int i;
    if (due_frames(self, m, time, &now, &due, &shown)) return 1;
    for (i = 0; i < 3; i++) {
        m->s[i] = shown.s[i];
        m->s_dot[i] = m->rate_mode == CAMERA_RATE_MODE_EXACT ? shown.s_dot[i]
                      : (m->steps == 0 ? 0.0 : (shown.s[i] - m->last_s[i]) / m->period);
    }
    m->s_valid = measured(m, due.status) ? 1.0 : 0.0;
    m->in_view = !(due.status & (FRAME_OUT_OF_VIEW | FRAME_HIDDEN));
    m->frame_dropped = (due.status & FRAME_DROPPED) != 0;
    m->marks_hidden = (due.status & FRAME_HIDDEN) != 0;
    m->outlier = (shown.status & FRAME_OUTLIER) != 0;
    m->clamping = m->clip && !in_image(m, m->s[0], m->s[1]);
    if (m->clip) {
        m->s[0] = fmin(fmax(m->s[0], 0.0), (double)m->width);
        m->s[1] = fmin(fmax(m->s[1], 0.0), (double)m->height);
    }
    return 0;
}

int model_step(ModelInstance *self, ModelData *m, double time, double h)
{
    Frame now, due, shown;
    long j;
    int i;
    if (m->steps == LONG_MAX) {
        model_error(self, "t = %.6g s: the frame counter is full (%ld frames)", time, m->steps);
        return 1;
    }
    if (due_frames(self, m, time, &now, &due, &shown)) return 1;
    if (m->clamping && !m->was_clamping)
        model_event(self, "t = %.6g s: the delivered point left the image; features clamped to its border", time);
    m->was_clamping = m->clamping;
    if (!measured(m, due.status) && m->was_valid)
        model_event(self, "t = %.6g s: the delivered frame is not measured (%s%s%s)", time,
                    due.status & FRAME_DROPPED ? "dropped " : "", due.status & FRAME_HIDDEN ? "hidden " : "",
                    due.status & FRAME_OUT_OF_VIEW ? "out of view" : "");
    m->was_valid = measured(m, due.status);
    if (m->was_valid) {
        m->held = due;
        m->has_held = 1;
    }
    for (i = 0; i < 3; i++) m->last_s[i] = shown.s[i];
    if (m->steps == 0) {
        /* the camera has been looking at the first scene for as long as the delay line reaches back */
        for (j = 0; j <= m->delay_frames; j++) m->line[j] = now;
    } else {
        m->line[m->steps % (m->delay_frames + 1)] = now;
    }
    /* the drop burst: the frame just captured either continues one or may start one */
    if (m->drop_left > 0)
        m->drop_left--;
    else if (m->fault_u[0] < m->drop_probability)
        m->drop_left = m->drop_burst - 1;
    m->steps++;
    m->period = h;
    draw_noise(m);
    draw_faults(m);
    return 0;
}

/* delay_frames is within [0, CAMERA_DELAY_FRAMES_MAX] (the layer checks the table's bounds), so every
 * frame_at index and line[] write is in bounds; what is left are the counters, flags and draws. */
int model_check_state(ModelInstance *self, const ModelData *m)
{
    int i;
    if (m->steps < 0 || m->steps == LONG_MAX) {
        model_error(self, "steps = %ld frames captured: must be >= 0 and < %ld", m->steps, LONG_MAX);
        return 1;
    }
    if (!(m->period >= 0.0 && m->period < INFINITY) || (m->steps > 0 && m->period == 0.0)) {
        model_error(self, "frame period %g s after %ld frames: must be finite, and > 0 once a frame is captured",
                    m->period, m->steps);
        return 1;
    }
    if ((m->clamping != 0 && m->clamping != 1) || (m->was_clamping != 0 && m->was_clamping != 1) ||
        (m->was_valid != 0 && m->was_valid != 1) || (m->has_held != 0 && m->has_held != 1)) {
        model_error(self, "flags clamping %d, was_clamping %d, was_valid %d, has_held %d: must be 0 or 1",
                    m->clamping, m->was_clamping, m->was_valid, m->has_held);
        return 1;
    }
    if (m->drop_left < 0 || m->drop_left >= m->drop_burst) {
        model_error(self, "drop_left = %d frames left in the burst: must be >= 0 and < drop_burst = %d",
                    m->drop_left, m->drop_burst);
        return 1;
    }
    for (i = 0; i < 3; i++)   /* draws are in (0, 1); 0 before the first initialization */
        if (!(m->fault_u[i] >= 0.0 && m->fault_u[i] < 1.0)) {
            model_error(self, "fault draw %d = %g: must be in [0, 1)", i, m->fault_u[i]);
            return 1;
        }
    for (i = 0; i < 3; i++)
        if (!isfinite(m->noise[i]) || !isfinite(m->last_s[i])) {
            model_error(self, "noise %g px or last delivered feature %g px (%d): must be finite", m->noise[i],
                        m->last_s[i], i);
            return 1;
        }
    if (m->held.status < 0 || m->held.status > FRAME_STATUS_ALL) {
        model_error(self, "held frame status %d: must be in [0, %d]", m->held.status, FRAME_STATUS_ALL);
        return 1;
    }
    for (i = 0; i <= CAMERA_DELAY_FRAMES_MAX; i++)
        if (m->line[i].status < 0 || m->line[i].status > FRAME_STATUS_ALL) {
            model_error(self, "frame %d of the delay line has status %d: must be in [0, %d]", i, m->line[i].status,
                        FRAME_STATUS_ALL);
            return 1;
        }
    return 0;
}
