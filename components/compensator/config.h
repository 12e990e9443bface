/* Compensator: the FMI variables (generated) plus the derivative filter and the regressor. */
#ifndef CONFIG_H
#define CONFIG_H

#include "variables.h"

typedef struct {
    MODEL_VARIABLES
    double w[3];       /* state of the filter that differentiates q'_d */
    double Phi[3][6];  /* regressor at the current time, kept for the adaptation step */
    int started;       /* 0 until the first step: w(0) = q'_d(0) */
} ModelData;

#endif
