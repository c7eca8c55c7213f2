/* fjgen runtime, single precision (Cortex-M4F and other FPUs without double). */
#include "fj_mpc.h"

#define FJ_REAL float
#define FJ_NAME(name) name##_f32
#include "fj_mpc_impl.inc"
