"""Public sizes are right: every buffer sized from the public macros alone, under ASan and UBSan.

For each example a host program includes the generated source (for its static joint descriptors)
and replays the self-test vectors twice: through the runtime's ``fj_mpc_step`` (and
``fj_mpc_fallback``) joint by joint, with the warm start, the observer state and the scratch each
``malloc``'d to exactly what the public macros give (``PREFIX_<JOINT>_MOVES``, ``FJ_DOB_STATE_LEN``,
the runtime's ``FJ_SCRATCH_LEN*`` for the joint's kind, which must equal
``PREFIX_<JOINT>_SCRATCH_LEN``), and through the generated step with a workspace ``malloc``'d to
``sizeof`` it. AddressSanitizer stops the program on a read or write past any of them. The torques
are compared with the vectors at the self-test's own tolerance (``<name>_vector_tolerance``,
bit-exact arithmetic plus what report.md allows), the statuses exactly.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from conftest import EXAMPLES, require_tool

import fjgen
from fjgen.emit import generate_design
from fjgen.resources import runtime_source

NAMES = sorted(p.stem for p in EXAMPLES.glob("*.yaml"))

#: The host program; %(P)s / %(p)s the prefix in upper / lower case, %(s)s the runtime suffix.
HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include <stdint.h>
#include <string.h>
#include "%(p)s.c"
#include "%(p)s_vectors.h"

static const int moves[%(P)s_NUM_JOINTS] = { %(moves)s };
static const int scratch_len[%(P)s_NUM_JOINTS] = { %(scratch)s };

/* the runtime's own macro for the joint's kind */
static int runtime_scratch(const fj_joint_%(s)s *jt)
{
    if (jt->sc_count > 0) {
        return FJ_SCRATCH_LEN_SC(jt->n_moves, jt->sc_count);
    }
    if (jt->method == FJ_METHOD_FAST_GRADIENT) {
        return FJ_SCRATCH_LEN(jt->n_moves);
    }
    return FJ_SCRATCH_LEN_AS(jt->n_moves);
}

static %(p)s_real real_of(%(bits)s b)
{
    %(p)s_real r;
    memcpy(&r, &b, sizeof r);
    return r;
}

static int check(const char *what, int tick, int i, %(p)s_real got, int status, %(p)s_real want,
                 int want_status)
{
    const %(p)s_real d = got - want;
    const %(p)s_real tol = %(p)s_vector_tolerance[i];
    if (!(d <= tol && d >= -tol) || status != want_status) {
        printf("MISMATCH %%s tick %%d joint %%d: %%.17g (status %%d), want %%.17g (status %%d)\n",
               what, tick, i, (double)got, status, (double)want, want_status);
        return 1;
    }
    return 0;
}

/* one tick of every joint through the runtime, each with its own exactly sized buffers */
static void tick_runtime(%(p)s_real **u_warm, %(p)s_real **dob, %(p)s_real **scratch,
                         %(p)s_real *tau_hold, int *bad_ticks, %(p)s_real in[][%(P)s_NUM_JOINTS],
                         %(p)s_real *tau_m, int *status)
{
    int i;
    for (i = 0; i < %(P)s_NUM_JOINTS; ++i) {
        const %(p)s_real x[2] = {in[0][i], in[1][i]};
        const %(p)s_real x_d[2] = {in[2][i], in[3][i]};
        fj_result_%(s)s res;
        fj_mpc_step_%(s)s(&%(p)s_joints[i], u_warm[i], dob[i], scratch[i], x, x_d, in[4][i],
                          %(theta_dot)s, &res);
        fj_mpc_fallback_%(s)s(&%(p)s_joints[i], &tau_hold[i], &bad_ticks[i], &res);
        tau_m[i] = res.tau_m;
        status[i] = res.status;
    }
}

static void reset_runtime(%(p)s_real **u_warm, %(p)s_real **dob, %(p)s_real *tau_hold, int *bad_ticks)
{
    int i;
    for (i = 0; i < %(P)s_NUM_JOINTS; ++i) {
        fj_mpc_reset_%(s)s(&%(p)s_joints[i], u_warm[i]);
        if (dob[i] != NULL) {
            fj_dob_reset_%(s)s(dob[i]);
        }
        tau_hold[i] = (%(p)s_real)0;
        bad_ticks[i] = 0;
    }
}

int main(void)
{
    %(p)s_real *u_warm[%(P)s_NUM_JOINTS];
    %(p)s_real *dob[%(P)s_NUM_JOINTS];
    %(p)s_real *scratch[%(P)s_NUM_JOINTS];
    %(p)s_real *tau_hold = malloc(sizeof(%(p)s_real) * %(P)s_NUM_JOINTS);
    int *bad_ticks = malloc(sizeof(int) * %(P)s_NUM_JOINTS);
    %(p)s_workspace *ws = malloc(sizeof *ws);
    %(p)s_input *gin = malloc(sizeof *gin);
    %(p)s_output *gout = malloc(sizeof *gout);
    %(p)s_real in[%(fields)d][%(P)s_NUM_JOINTS];
    %(p)s_real tau_m[%(P)s_NUM_JOINTS];
    int status[%(P)s_NUM_JOINTS];
    int bad = 0;
    int set, k, f, i, pass;
    for (i = 0; i < %(P)s_NUM_JOINTS; ++i) {
        const int need = runtime_scratch(&%(p)s_joints[i]);
        if (need != scratch_len[i] || %(p)s_joints[i].n_moves != moves[i]) {
            printf("MACRO joint %%d: runtime scratch %%d, header %%d\n", i, need, scratch_len[i]);
            ++bad;
        }
        u_warm[i] = malloc(sizeof(%(p)s_real) * (size_t)moves[i]);
        dob[i] = %(P)s_HAS_OBSERVER ? malloc(sizeof(%(p)s_real) * FJ_DOB_STATE_LEN) : NULL;
        scratch[i] = malloc(sizeof(%(p)s_real) * (size_t)need);
    }
    for (pass = 0; pass < 2; ++pass) { /* 0: runtime, per-joint buffers; 1: the generated step */
        const char *what = (pass == 0) ? "runtime" : "step";
        for (set = 0; set <= %(P)s_VECTOR_SETS; ++set) { /* the last "set": the hostile ticks */
            const int ticks = (set < %(P)s_VECTOR_SETS) ? %(P)s_VECTOR_TICKS : %(P)s_HOSTILE_TICKS;
            reset_runtime(u_warm, dob, tau_hold, bad_ticks);
            %(p)s_init(ws);
            for (k = 0; k < ticks; ++k) {
                for (f = 0; f < %(fields)d; ++f) {
                    for (i = 0; i < %(P)s_NUM_JOINTS; ++i) {
                        in[f][i] = (set < %(P)s_VECTOR_SETS) ? %(p)s_vector_in[set][k][f][i]
                                                            : real_of(%(p)s_hostile_in[k][f][i]);
                    }
                }
                if (pass == 0) {
                    tick_runtime(u_warm, dob, scratch, tau_hold, bad_ticks, in, tau_m, status);
                } else {
                    for (i = 0; i < %(P)s_NUM_JOINTS; ++i) {
                        gin->tau[i] = in[0][i];
                        gin->tau_dot[i] = in[1][i];
                        gin->tau_d[i] = in[2][i];
                        gin->tau_d_dot[i] = in[3][i];
                        gin->a_q_hat[i] = in[4][i];
                        %(gin_theta)s
                    }
                    %(p)s_step(ws, gin, gout);
                    for (i = 0; i < %(P)s_NUM_JOINTS; ++i) {
                        tau_m[i] = gout->tau_m[i];
                        status[i] = gout->status[i];
                    }
                }
                for (i = 0; i < %(P)s_NUM_JOINTS; ++i) {
                    if (set < %(P)s_VECTOR_SETS) {
                        bad += check(what, k, i, tau_m[i], status[i], %(p)s_vector_tau_m[set][k][i],
                                     %(p)s_vector_status[set][k][i]);
                    } else {
                        bad += check(what, k, i, tau_m[i], status[i], %(p)s_hostile_tau_m[k][i],
                                     %(p)s_hostile_status[k][i]);
                    }
                }
            }
        }
    }
    for (i = 0; i < %(P)s_NUM_JOINTS; ++i) {
        free(u_warm[i]);
        free(dob[i]);
        free(scratch[i]);
    }
    free(tau_hold);
    free(bad_ticks);
    free(ws);
    free(gin);
    free(gout);
    printf("mismatches %%d\n", bad);
    return bad == 0 ? 0 : 1;
}
"""


def _harness(gen: Path, design: fjgen.Design) -> str:
    cfg = design.config
    prefix = cfg.name
    observer = design.has_observer
    big = prefix.upper()
    return HARNESS % {
        "p": prefix,
        "P": prefix.upper(),
        "s": "f32" if cfg.precision == "float" else "f64",
        "bits": "uint32_t" if cfg.precision == "float" else "uint64_t",
        "fields": len(design.input_fields),
        "moves": ", ".join(f"{big}_{jd.config.name.upper()}_MOVES" for jd in design.joints),
        "scratch": ", ".join(f"{big}_{jd.config.name.upper()}_SCRATCH_LEN" for jd in design.joints),
        "theta_dot": "in[5][i]" if observer else f"({prefix}_real)0",
        "gin_theta": "gin->theta_dot[i] = in[5][i];" if observer else "",
    }


@pytest.mark.parametrize("name", NAMES)
def test_buffers_sized_by_the_public_macros(tmp_path, name):
    cc = require_tool("gcc")
    design = fjgen.design(fjgen.load_config(EXAMPLES / f"{name}.yaml"))
    gen = tmp_path / name
    generate_design(design, gen)
    prog = tmp_path / "sizes.c"
    prog.write_text(_harness(gen, design))
    runtime = gen / runtime_source(design.config.precision)
    exe = tmp_path / "sizes"
    cmd = [
        cc,
        "-std=c99",
        "-O1",
        "-g",
        "-fno-omit-frame-pointer",
        "-fsanitize=address,undefined",
        "-fno-sanitize-recover=all",
        "-I",
        str(gen),
        str(prog),
        str(runtime),
        "-o",
        str(exe),
    ]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    env = {"ASAN_OPTIONS": "detect_leaks=1", "UBSAN_OPTIONS": "print_stacktrace=1"}
    run = subprocess.run([str(exe)], capture_output=True, text=True, env=env)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "mismatches 0" in run.stdout


def test_too_short_scratch_is_caught(tmp_path):
    """The check can fail: the same harness with the state-row joint's scratch one real short of
    what fj_state_das carves (the old FJ_SCRATCH_LEN_SC counted 5 of its 8 vectors) stops under
    ASan, or its header macro disagrees with the runtime's."""
    cc = require_tool("gcc")
    design = fjgen.design(fjgen.load_config(EXAMPLES / "testbed_gearbox.yaml"))
    gen = tmp_path / "gen"
    generate_design(design, gen)
    text = _harness(gen, design).replace(
        f"scratch[i] = malloc(sizeof({design.config.name}_real) * (size_t)need);",
        f"scratch[i] = malloc(sizeof({design.config.name}_real) * (size_t)(need - 1));",
    )
    assert "need - 1" in text
    prog = tmp_path / "short.c"
    prog.write_text(text)
    exe = tmp_path / "short"
    subprocess.run(
        [
            cc,
            "-std=c99",
            "-O1",
            "-g",
            "-fsanitize=address",
            "-I",
            str(gen),
            str(prog),
            str(gen / "fj_mpc_f32.c"),
            "-o",
            str(exe),
        ],
        check=True,
        capture_output=True,
    )
    run = subprocess.run([str(exe)], capture_output=True, text=True)
    assert run.returncode != 0 and "heap-buffer-overflow" in run.stderr


def test_selftest_refuses_fast_math(tmp_path):
    """The self-test source includes fj_mpc.h, so it alone also stops a -ffast-math build."""
    cc = require_tool("gcc")
    gen = tmp_path / "testbed"
    fjgen.generate(EXAMPLES / "testbed.yaml", gen)
    run = subprocess.run(
        [
            cc,
            "-std=c99",
            "-O2",
            "-ffast-math",
            "-I",
            str(gen),
            "-c",
            str(gen / "testbed_selftest.c"),
            "-o",
            str(tmp_path / "s.o"),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode != 0 and "fjgen: -ffast-math" in run.stderr
