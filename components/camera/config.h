/* Camera: the FMI variables (generated) plus the delay line and the noise generator. */
#ifndef CONFIG_H
#define CONFIG_H

#include "variables.h"

typedef struct {
    double s[3];      /* features [x1, y1, d_I], px, noise included */
    double s_dot[3];  /* exact feature rate at capture, px/s */
} Frame;

typedef struct {
    MODEL_VARIABLES
    Frame line[CAMERA_DELAY_FRAMES_MAX + 1]; /* frame captured at step j lives in line[j mod (delay_frames + 1)] */
    long steps;                /* frames captured so far (= completed steps) */
    double noise[3];           /* noise of the frame to be captured at the current time, px */
    double period;             /* length of the last step, s */
    unsigned long long rng;    /* splitmix64 state */
    int clamping;              /* clip is on and the delivered point lies outside the image */
    int was_clamping;          /* clamping at the last step, to report each start once (logEvents) */
} ModelData;

#endif
