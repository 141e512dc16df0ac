#include <math.h>
#include <string.h>

#include "expm.h"

static void matmul(int n, const double *a, const double *b, double *out) {
    int i, j, k;
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            double s = 0.0;
            for (k = 0; k < n; k++) s += a[i * n + k] * b[k * n + j];
            out[i * n + j] = s;
        }
}

void expm(int n, const double *M, double *out) {
    double X[EXPM_MAX * EXPM_MAX], term[EXPM_MAX * EXPM_MAX], tmp[EXPM_MAX * EXPM_MAX];
    double norm = 0.0, scale;
    int i, j, k, squarings = 0;
    /* 1-norm (max column sum) decides how often to halve before the series. */
    for (j = 0; j < n; j++) {
        double s = 0.0;
        for (i = 0; i < n; i++) s += fabs(M[i * n + j]);
        if (s > norm) norm = s;
    }
    while (norm > 0.5) { norm *= 0.5; squarings++; }
    scale = ldexp(1.0, -squarings);
    for (i = 0; i < n * n; i++) X[i] = M[i] * scale;
    /* Taylor series: out = I + X + X^2/2! + ... */
    memset(out, 0, sizeof(double) * n * n);
    memcpy(term, X, sizeof(double) * n * n);
    for (i = 0; i < n; i++) out[i * n + i] = 1.0;
    for (k = 1; k <= 18; k++) {
        for (i = 0; i < n * n; i++) out[i] += term[i];
        matmul(n, term, X, tmp);
        for (i = 0; i < n * n; i++) term[i] = tmp[i] / (k + 1);
    }
    for (k = 0; k < squarings; k++) {
        matmul(n, out, out, tmp);
        memcpy(out, tmp, sizeof(double) * n * n);
    }
}
