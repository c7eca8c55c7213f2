/* fj_mpc_kinds.h: the solver kinds the fjgen runtime compiles. This copy, beside the runtime's
 * sources, compiles every kind; fjgen writes its own next to each generated controller, with 0
 * for the kinds none of its joints uses. */
#ifndef FJ_MPC_KINDS_H
#define FJ_MPC_KINDS_H
#define FJ_WITH_FAST_GRADIENT 1
#define FJ_WITH_ACTIVE_SET 1
#define FJ_WITH_EXPLICIT 1
#define FJ_WITH_STATE_ROWS 1
#endif /* FJ_MPC_KINDS_H */
