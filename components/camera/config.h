/* Camera: the FMI variables (generated) plus the delay line, the generators and the sensor's memory. */
#ifndef CONFIG_H
#define CONFIG_H

#include "variables.h"

/* Why a captured frame is not (or not faithfully) a measurement: bits of Frame.status. */
enum {
    FRAME_DROPPED = 1,      /* lost in a drop burst */
    FRAME_HIDDEN = 2,       /* captured in an occlusion window */
    FRAME_OUT_OF_VIEW = 4,  /* a mark outside the image or behind the camera */
    FRAME_OUTLIER = 8,      /* the tool mark is displaced by outlier_px */
    FRAME_STATUS_ALL = 15
};

typedef struct {
    double s[3];      /* features [x1, y1, d_I], px, noise and outlier included */
    double s_dot[3];  /* exact feature rate at capture, px/s */
    int status;       /* FRAME_* bits */
} Frame;

typedef struct {
    MODEL_VARIABLES
    Frame line[CAMERA_DELAY_FRAMES_MAX + 1]; /* frame captured at step j lives in line[j mod (delay_frames + 1)] */
    long steps;                /* frames captured so far (= completed steps) */
    double noise[3];           /* noise of the frame to be captured at the current time, px */
    double period;             /* length of the last step, s */
    unsigned long long rng;    /* splitmix64 state of the pixel noise */
    unsigned long long fault_rng; /* splitmix64 state of the drop and outlier draws, a stream of its own */
    double fault_u[3];         /* the current frame's draws in (0, 1): drop, outlier, outlier direction */
    int drop_left;             /* frames still to be lost in the current drop burst, after the current one */
    Frame held;                /* the last measured frame delivered (what `unmeasured = hold` repeats) */
    int has_held;              /* a measured frame has been delivered */
    double last_s[3];          /* features delivered at the last step, before clipping (difference rate), px */
    int clamping;              /* clip is on and the delivered point lies outside the image */
    int was_clamping;          /* clamping at the last step, to report each start once (logEvents) */
    int was_valid;             /* s_valid at the last step, to report each loss of measurement once (logEvents) */
} ModelData;

#endif
