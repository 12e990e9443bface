/* Visual controller: the FMI variables (generated) plus what the adaptation step reuses and what
 * it keeps of the last valid features. */
#ifndef CONFIG_H
#define CONFIG_H

#include "variables.h"

typedef struct {
    MODEL_VARIABLES
    double phi[3][3];  /* phi_c at the current time, kept for the adaptation step */
    int was_singular;  /* singular flag at the last step, to warn once per entry */
    double last_s[3];      /* the last valid features, px */
    double last_s_dot[3];  /* and their rate, px/s */
    double last_q_dot_d[3]; /* the last command computed from valid features (rad/s, rad/s, m/s) */
    int has_last;          /* valid features have been seen */
    int missing_before;    /* consecutive steps without valid features before the current one */
} ModelData;

#endif
