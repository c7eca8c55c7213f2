/* fjgen runtime, double precision (hosts, Cortex-M7 with double FPU). */
#include <stdint.h>
#include "fj_mpc.h"

#define FJ_REAL double
/* IEEE binary64: the finiteness checks read the exponent field of the bit pattern */
#define FJ_BITS uint64_t
#define FJ_EXP_MASK UINT64_C(0x7FF0000000000000)
#define FJ_FRAC_MASK UINT64_C(0x000FFFFFFFFFFFFF)
#define FJ_NAME(name) name##_f64
#ifndef FJ_MPC_ALLOW_UNSAFE_MATH
/* gcc -fsingle-precision-constant rounds every unsuffixed constant to float, the tables too, and
 * no macro tells: 2^24 + 1 is a double but no float, so the array size is -1 exactly then. */
typedef char fj_mpc_error_fsingle_precision_constant_rounds_double_constants[((long)16777217.0 == 16777217L) ? 1 : -1];
/* fj_mpc_reset names the check, so the type is in use (MISRA C:2012 rule 2.3) */
#define FJ_CONSTANT_CHECK fj_mpc_error_fsingle_precision_constant_rounds_double_constants
#endif
/* the runtime by kind, each file compiled when its FJ_WITH_* of fj_mpc_kinds.h is 1; fj_base.inc
 * first, fj_step.inc (the entry points) last */
#include "fj_base.inc"
#include "fj_explicit.inc"
#include "fj_das.inc"
#include "fj_das_rows.inc"
#include "fj_fgm.inc"
#include "fj_step.inc"
