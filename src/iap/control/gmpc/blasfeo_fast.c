/* Exact, faster versions of BLASFEO routines that HPIPM calls in every interior-point
 * iteration (iap.control.gmpc.blasfeo_fast loads this library ahead of libblasfeo, so
 * that libhpipm's calls bind here; the exported C driver links it in).
 *
 * The wheel's BLASFEO computes the infinity norm with one call of libm's fmax per
 * element (objdump of blasfeo_dvecnrm_inf): about 9 % of a gmpc step's solver time,
 * perf, paper-flight. The version here returns the same double for every input:
 * max_i |x_i| (the maximum is exact, so the order does not matter), 0 for m <= 0, and
 * NaN when any element is NaN, as the wheel's does. The Python loader checks that
 * against the installed library before it installs this one.
 *
 * Our code, not BLASFEO's: only the declaration below follows BLASFEO's public header
 * (blasfeo_common.h, its high-performance layout: the data pointer is the second field).
 */
#include <math.h>

struct blasfeo_dvec {
    double *mem;
    double *pa;
    int m;
    int pm;
    int memsize;
};

/* calls of the routines below since the library was loaded: lets a test see that
 * HPIPM really reaches them */
static long long calls;

long long iap_blasfeo_fast_calls(void) { return calls; }

/* ||x[xi:xi+m]||_inf into *ptr_norm (BLASFEO's signature and result) */
void blasfeo_dvecnrm_inf(int m, struct blasfeo_dvec *sx, int xi, double *ptr_norm)
{
    const double *x = sx->pa + xi;
    double norm = 0.0;
    int nan = 0;
    for (int ii = 0; ii < m; ii++) {
        double a = fabs(x[ii]);
        nan |= (a != a);
        norm = a > norm ? a : norm;
    }
    calls++;
    *ptr_norm = nan ? NAN : norm;
}
