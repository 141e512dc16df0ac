#include <math.h>

#include "stribeck.h"

StribeckParameters stribeck_from_variables(const double *r, unsigned vr_T_C, unsigned vr_T_S, unsigned vr_omega_S,
                                           unsigned vr_sigma_2) {
    StribeckParameters p;
    p.T_C = r[vr_T_C];
    p.T_S = r[vr_T_S];
    p.omega_S = r[vr_omega_S];
    p.sigma_2 = r[vr_sigma_2];
    return p;
}

double stribeck_magnitude(const StribeckParameters *p, double w) {
    double x;
    /* With T_S == T_C the exponential term vanishes and omega_S may be 0 (e.g. "no contact"). */
    if (p->T_S == p->T_C) return p->T_C;
    x = w / p->omega_S;
    return p->T_C + (p->T_S - p->T_C) * exp(-x * x);
}

double stribeck_kinetic(const StribeckParameters *p, double w, int direction) {
    return direction * stribeck_magnitude(p, w) + p->sigma_2 * w;
}

double stribeck_torque(const StribeckParameters *p, double w) {
    if (w > 0.0) return stribeck_kinetic(p, w, 1);
    if (w < 0.0) return stribeck_kinetic(p, w, -1);
    return 0.0;
}

int stribeck_has_contact(const StribeckParameters *p) {
    return p->T_C != 0.0 || p->T_S != 0.0 || p->sigma_2 != 0.0;
}

const char *stribeck_check(const StribeckParameters *p) {
    if (p->T_C < 0.0) return "T_C (Coulomb friction) must be >= 0";
    if (p->T_S < 0.0) return "T_S (static friction) must be >= 0";
    if (p->sigma_2 < 0.0) return "sigma_2 (viscous friction) must be >= 0";
    if (p->T_S < p->T_C) return "T_S (static friction) must be >= T_C (Coulomb friction)";
    if (p->T_S != p->T_C && !(p->omega_S > 0.0)) return "omega_S (Stribeck speed) must be > 0 when T_S != T_C";
    if (p->omega_S < 0.0) return "omega_S (Stribeck speed) must be >= 0";
    return 0;
}
