/* Visual controller: the FMI variables (generated) plus what the adaptation step reuses. */
#ifndef CONFIG_H
#define CONFIG_H

#include "variables.h"

typedef struct {
    MODEL_VARIABLES
    double phi[3][3];  /* phi_c at the current time, kept for the adaptation step */
    int was_singular;  /* singular flag at the last step, to warn once per entry */
} ModelData;

#endif
