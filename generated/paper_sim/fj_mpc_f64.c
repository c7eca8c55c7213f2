/* fjgen runtime, double precision (hosts, Cortex-M7 with double FPU). */
#include "fj_mpc.h"

#define FJ_REAL double
#define FJ_NAME(name) name##_f64
#include "fj_mpc_impl.inc"
