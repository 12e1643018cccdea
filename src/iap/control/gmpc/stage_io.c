/* Whole-horizon data transfer to and from a generated acados solver, one call each.
 *
 * The controller sets every stage's parameters, the initial guess and some constraint
 * rows every outer step, and reads the iterate back. acados' C interface takes one
 * stage per call; through ctypes each call costs about a microsecond of Python, 40 to
 * 80 calls a channel and step. These loops make each transfer one call. They take
 * acados' own functions as pointers (from the loaded solver library), so this file
 * links against nothing and is compiled once (iap.control.gmpc.stage_io).
 */
#include <stddef.h>

/* {name}_acados_update_params(capsule, stage, p, np) */
typedef int (*iap_params_fn)(void *capsule, int stage, double *p, int np);
/* ocp_nlp_out_set / ocp_nlp_out_get(config, dims, out, stage, field, value) */
typedef void (*iap_out_fn)(void *config, void *dims, void *out, int stage,
                           const char *field, void *value);
/* ocp_nlp_constraints_model_set(config, dims, in, stage, field, value) */
typedef int (*iap_in_fn)(void *config, void *dims, void *in, int stage,
                         const char *field, void *value);

/* Stages 0..n-1 from the rows of p (n, np), row-major. Returns the first non-zero
 * status, or 0. */
int iap_set_params(iap_params_fn f, void *capsule, double *p, int n, int np)
{
    for (int i = 0; i < n; i++) {
        int status = f(capsule, i, p + (size_t)i * np, np);
        if (status)
            return status;
    }
    return 0;
}

/* Field `field` of stages 0..n-1, to or from the rows of v (n, width), row-major. */
void iap_out_stages(iap_out_fn f, void *config, void *dims, void *out, const char *field,
                    int n, double *v, int width)
{
    for (int i = 0; i < n; i++)
        f(config, dims, out, i, field, v + (size_t)i * width);
}

/* Field `field` of the listed stages (n of them) from the blocks of v, `block` doubles
 * each, in the layout acados reads (column-major for a matrix). Returns the first
 * non-zero status, or 0. */
int iap_in_stages(iap_in_fn f, void *config, void *dims, void *in, const char *field,
                  const int *stages, int n, double *v, int block)
{
    for (int i = 0; i < n; i++) {
        int status = f(config, dims, in, stages[i], field, v + (size_t)i * block);
        if (status)
            return status;
    }
    return 0;
}
