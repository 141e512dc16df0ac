/* StribeckFriction: the friction law alone, T_fric = f(omega), for composing with other plants and for
 * checking measured curves. Defaults are granite at rig scale (paper Table I). */
#include "framework.h"
#include "stribeck.h"

static StribeckParameters parameters_of(const Instance *inst) {
    return stribeck_from_variables(inst->r, VR_T_C, VR_T_S, VR_omega_S, VR_sigma_2);
}

void model_reset(Instance *inst) { (void)inst; }

int model_check_parameters(Instance *inst) {
    const StribeckParameters p = parameters_of(inst);
    const char *problem = stribeck_check(&p);
    if (problem) {
        LOG_ERROR(inst, "unphysical friction parameters: %s (T_C = %g, T_S = %g, omega_S = %g, sigma_2 = %g)",
                  problem, p.T_C, p.T_S, p.omega_S, p.sigma_2);
        return -1;
    }
    return 0;
}

void model_initialize(Instance *inst) { model_update_outputs(inst); }

int model_do_step(Instance *inst, double h) {
    (void)h;
    model_update_outputs(inst);
    return 0;
}

void model_update_outputs(Instance *inst) {
    const StribeckParameters p = parameters_of(inst);
    inst->r[VR_T_fric] = stribeck_torque(&p, inst->r[VR_omega]);
}
