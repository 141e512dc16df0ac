/* Shared FMI 2.0 co-simulation framework of the drillbench models.
 *
 * Every model keeps all its variables as doubles in `r[]`, indexed by value reference; the value
 * references, names, causalities and start values are generated into `variables.h` from the model's
 * `model.toml` (the same table generates modelDescription.xml, so the two cannot drift).
 * A model provides the hooks declared at the end of this file.
 */
#ifndef DRILLBENCH_FRAMEWORK_H
#define DRILLBENCH_FRAMEWORK_H

#include "fmi2Functions.h"
#include "variables.h"   /* generated: MODEL_IDENTIFIER, MODEL_GUID, N_REALS, VR_*, variable table */
#include "config.h"      /* model-specific: ModelState */

typedef enum { PHASE_INSTANTIATED, PHASE_INITIALIZATION, PHASE_STEP, PHASE_TERMINATED, PHASE_ERROR } Phase;

typedef struct {
    char *instance_name;
    fmi2CallbackFunctions callbacks;
    fmi2Boolean logging_on;
    Phase phase;
    double time;
    double r[N_REALS];
    ModelState state;
} Instance;

/* Report through the FMI logger (always for errors; other categories only with logging on). */
void log_message(Instance *inst, fmi2Status status, const char *category, const char *fmt, ...);
#define LOG_ERROR(inst, ...) log_message((inst), fmi2Error, "logStatusError", __VA_ARGS__)

/* ---- model hooks ---- */
/* Called after the start values are restored (instantiate, reset): set the model's own state. */
void model_reset(Instance *inst);
/* Check parameters when leaving initialization; return 0 if valid, else log why and return -1. */
int model_check_parameters(Instance *inst);
/* Called once when initialization ends (parameters valid): prepare state and outputs. */
void model_initialize(Instance *inst);
/* Advance the model from inst->time by h > 0; return 0 on success, else log why and return -1. */
int model_do_step(Instance *inst, double h);
/* Bring the outputs up to date with the current state and inputs (direct feedthrough). */
void model_update_outputs(Instance *inst);

#endif
