/* Target: only the FMI variables; its state is the time the FMI layer keeps. */
#ifndef CONFIG_H
#define CONFIG_H

#include "variables.h"

typedef struct {
    MODEL_VARIABLES
} ModelData;

#endif
