/* iap exported MPC: replay the recorded closed loop through the generated solvers.
 *
 * Written by `iap export-solver` next to the generated acados solvers (solvers/) and
 * the loop file (loop.bin; format in iap/export/record.py). No Python: the loop file
 * holds every number the controller sent to its solvers at each outer step (the
 * measured state, the reference and the disturbance estimate packed as parameters,
 * the warm start, the per-stage constraint rows); this driver sends the same numbers
 * to the same solvers, times every call, and compares each solve's status and first
 * input with what the Python controller got.
 *
 * Usage: ./replay [loop.bin]     (default: loop.bin next to the working directory)
 * Prints a table and one JSON line; exit code 0 when every command matches to 1e-9.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "acados_c/ocp_nlp_interface.h"
#include "solvers.h"

#define TOLERANCE 1e-9
enum { OP_COST = 1, OP_CONSTRAINT, OP_ITERATE, OP_PARAMS, OP_RESET, OP_SOLVE, OP_STEP };

typedef struct {
    int32_t op, solver, stage;
    char field[16];
    int32_t n;
    double *data;
} record_t;

typedef struct {
    void *capsule;
    ocp_nlp_config *config;
    ocp_nlp_dims *dims;
    ocp_nlp_in *in;
    ocp_nlp_out *out;
    int nu;
} solver_t;

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int32_t read_i32(FILE *f) {
    int32_t v;
    if (fread(&v, sizeof v, 1, f) != 1) {
        fprintf(stderr, "error: loop file ended early\n");
        exit(2);
    }
    return v;
}

static void read_bytes(FILE *f, void *dst, size_t n) {
    if (n && fread(dst, 1, n, f) != n) {
        fprintf(stderr, "error: loop file ended early\n");
        exit(2);
    }
}

/* The header's solvers must be the ones compiled in, in the same order. */
static void check_header(FILE *f) {
    char magic[8];
    read_bytes(f, magic, 8);
    if (memcmp(magic, "IAPLOOP1", 8) != 0) {
        fprintf(stderr, "error: not an iap loop file (magic)\n");
        exit(2);
    }
    int32_t n = read_i32(f);
    if (n != IAP_N_SOLVERS) {
        fprintf(stderr, "error: loop file has %d solvers, driver %d\n", n, IAP_N_SOLVERS);
        exit(2);
    }
    for (int i = 0; i < n; i++) {
        char name[128] = {0};
        int32_t len = read_i32(f);
        if (len <= 0 || len >= (int32_t)sizeof name) exit(2);
        read_bytes(f, name, (size_t)len);
        int32_t nx = read_i32(f), nu = read_i32(f), N = read_i32(f);
        (void)nx;
        (void)N;
        if (strcmp(name, IAP_SOLVERS[i].name) != 0 || nu != IAP_SOLVERS[i].nu) {
            fprintf(stderr, "error: loop file solver %d is %s, driver has %s\n", i, name,
                    IAP_SOLVERS[i].name);
            exit(2);
        }
    }
}

static record_t *read_records(FILE *f, size_t *count) {
    size_t cap = 1 << 14, k = 0;
    record_t *r = malloc(cap * sizeof *r);
    int32_t op;
    while (fread(&op, sizeof op, 1, f) == 1) {
        if (k == cap) r = realloc(r, (cap *= 2) * sizeof *r);
        record_t *x = &r[k++];
        x->op = op;
        x->solver = read_i32(f);
        x->stage = read_i32(f);
        int32_t flen = read_i32(f);
        if (flen < 0 || flen >= (int32_t)sizeof x->field) exit(2);
        memset(x->field, 0, sizeof x->field);
        read_bytes(f, x->field, (size_t)flen);
        x->n = read_i32(f);
        x->data = malloc((size_t)(x->n > 0 ? x->n : 1) * sizeof(double));
        read_bytes(f, x->data, (size_t)x->n * sizeof(double));
    }
    *count = k;
    return r;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double percentile(double *v, size_t n, double q) {
    if (!n) return NAN;
    qsort(v, n, sizeof *v, cmp_double);
    double pos = q * (double)(n - 1);
    size_t lo = (size_t)pos;
    size_t hi = lo + 1 < n ? lo + 1 : lo;
    return v[lo] + (pos - (double)lo) * (v[hi] - v[lo]);
}

int main(int argc, char **argv) {
    const char *path = argc > 1 ? argv[1] : "loop.bin";
    FILE *f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "error: cannot open the loop file %s\n", path);
        return 2;
    }
    check_header(f);
    size_t n_rec;
    record_t *rec = read_records(f, &n_rec);
    fclose(f);

    solver_t s[IAP_N_SOLVERS];
    for (int i = 0; i < IAP_N_SOLVERS; i++) {
        const iap_solver_api *a = &IAP_SOLVERS[i];
        s[i].capsule = a->create_capsule();
        if (a->create(s[i].capsule) != 0) {
            fprintf(stderr, "error: creating solver %s failed\n", a->name);
            return 1;
        }
        s[i].config = a->get_config(s[i].capsule);
        s[i].dims = a->get_dims(s[i].capsule);
        s[i].in = a->get_in(s[i].capsule);
        s[i].out = a->get_out(s[i].capsule);
        s[i].nu = a->nu;
    }

    size_t n_steps = 0;
    for (size_t k = 0; k < n_rec; k++) n_steps += rec[k].op == OP_STEP;
    double *step_ms = calloc(n_steps + 1, sizeof(double));
    double *solve_ms = calloc(n_steps + 1, sizeof(double));
    double max_diff = 0.0, u0[16];
    long step = -1, solves = 0, status_mismatch = 0;
    double step_t0 = 0.0;
    for (size_t k = 0; k < n_rec; k++) {
        record_t *r = &rec[k];
        if (r->op == OP_STEP) {
            if (step >= 0) step_ms[step] = 1e3 * (now_s() - step_t0);
            step++;
            step_t0 = now_s();
            continue;
        }
        solver_t *x = &s[r->solver];
        const iap_solver_api *a = &IAP_SOLVERS[r->solver];
        switch (r->op) {
        case OP_COST:
            ocp_nlp_cost_model_set(x->config, x->dims, x->in, r->stage, r->field, r->data);
            break;
        case OP_CONSTRAINT:
            ocp_nlp_constraints_model_set(x->config, x->dims, x->in, r->stage, r->field,
                                          r->data);
            break;
        case OP_ITERATE:
            ocp_nlp_out_set(x->config, x->dims, x->out, r->stage, r->field, r->data);
            break;
        case OP_PARAMS:
            a->update_params(x->capsule, r->stage, r->data, r->n);
            break;
        case OP_RESET:
            a->reset(x->capsule, 1);
            break;
        case OP_SOLVE: {
            double t0 = now_s();
            int status = a->solve(x->capsule);
            double dt = 1e3 * (now_s() - t0);
            if (step >= 0) solve_ms[step] += dt;
            solves++;
            status_mismatch += status != (int)r->data[0];
            ocp_nlp_out_get(x->config, x->dims, x->out, 0, "u", u0);
            for (int j = 0; j < x->nu; j++) {
                double d = fabs(u0[j] - r->data[1 + j]);
                if (!(d <= max_diff)) max_diff = d; /* NaN counts as a mismatch */
            }
            break;
        }
        default:
            fprintf(stderr, "error: unknown op %d in the loop file\n", r->op);
            return 2;
        }
    }
    if (step >= 0) step_ms[step] = 1e3 * (now_s() - step_t0);
    /* the first step (cold, solved to convergence) apart, as the Python statistics do */
    size_t skip = n_steps > 1 ? 1 : 0, m = n_steps - skip;
    double *st = step_ms + skip, *so = solve_ms + skip;
    double step_med = percentile(st, m, 0.5), step_p99 = percentile(st, m, 0.99);
    double step_max = m ? st[m - 1] : NAN;
    double solve_med = percentile(so, m, 0.5), solve_p99 = percentile(so, m, 0.99);
    int ok = max_diff <= TOLERANCE && status_mismatch == 0;

    printf("outer steps %zu (timed: %zu, the first apart), solves %ld, solvers %d\n", n_steps, m,
           solves, IAP_N_SOLVERS);
    printf("%-34s%12s%12s%12s\n", "per outer step (ms)", "median", "p99", "max");
    printf("%-34s%12.4f%12.4f%12.4f\n", "all solver calls (data + solves)", step_med, step_p99,
           step_max);
    printf("%-34s%12.4f%12.4f%12s\n", "solves only", solve_med, solve_p99, "");
    printf("largest |u0 - recorded u0|: %.3g (tolerance %g); status mismatches: %ld -> %s\n",
           max_diff, TOLERANCE, status_mismatch, ok ? "match" : "MISMATCH");
    printf("{\"benchmark\": \"export_solver\", \"steps\": %zu, \"solves\": %ld, "
           "\"median_ms\": %.6f, \"p99_ms\": %.6f, \"max_ms\": %.6f, "
           "\"solve_median_ms\": %.6f, \"solve_p99_ms\": %.6f, "
           "\"max_abs_diff\": %.6g, \"status_mismatches\": %ld, \"match\": %s}\n",
           n_steps, solves, step_med, step_p99, step_max, solve_med, solve_p99, max_diff,
           status_mismatch, ok ? "true" : "false");
    return ok ? 0 : 1;
}
