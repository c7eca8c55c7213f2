/* fjgen runtime, single precision (Cortex-M4F and other FPUs without double). */
#include <stdint.h>
#include "fj_mpc.h"

#define FJ_REAL float
/* IEEE binary32: the finiteness checks read the exponent field of the bit pattern */
#define FJ_BITS uint32_t
#define FJ_EXP_MASK UINT32_C(0x7F800000)
#define FJ_FRAC_MASK UINT32_C(0x007FFFFF)
#define FJ_NAME(name) name##_f32
/* the runtime by kind, each file compiled when its FJ_WITH_* of fj_mpc_kinds.h is 1; fj_base.inc
 * first, fj_step.inc (the entry points) last */
#include "fj_base.inc"
#include "fj_explicit.inc"
#include "fj_das.inc"
#include "fj_das_rows.inc"
#include "fj_fgm.inc"
#include "fj_step.inc"
