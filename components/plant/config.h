/* Plant: the FMI variables (generated) and the integrator state. */
#ifndef CONFIG_H
#define CONFIG_H

#include "variables.h"

typedef struct {
    MODEL_VARIABLES
} ModelData;

#endif
