"""Torque controllers of the closed loop, all behind the same pre-compensation (5):
the generated MPC (through cffi, or its numpy twin, or with the QP solved exactly) and
feedback linearisation (4), nominal or saturated."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config
from ..design import Design, design
from ..solvers.twin import DobTwin


class MpcController:
    """The generated controller; ``backend`` "c" (cffi), "twin" (numpy twin of the C code) or
    "exact" (every tick's QP solved exactly, for comparison).

    ``reference`` "mpc": exactly the controller ``fjgen`` generates for ``config``, each joint
    with its configured reference model; "mcr" or "mnr": that reference for every joint.
    """

    def __init__(self, config: Config, reference: str, workdir: Path, backend: str = "c"):
        if reference == "mpc":
            cfg = config
        elif reference in ("mcr", "mnr"):
            joints = tuple(replace(j, mpc=replace(j.mpc, reference=reference)) for j in config.joints)
            cfg = replace(config, name=f"{config.name}_{reference}", joints=joints)
        else:
            raise ValueError(f"reference must be mpc, mcr or mnr, got {reference!r}")
        joints = cfg.joints
        self.config = cfg
        self.design: Design = design(cfg)
        self.backend = backend
        self.dtype = self.design.dtype
        if backend == "c":
            from .build import build_with_loop

            self.ctl: Any = build_with_loop(cfg, workdir)
        elif backend == "twin":
            self.twins = [self.design.step_twin(j) for j in range(len(self.design.joints))]
        self.lo = np.array([j.config.tau_m_min for j in self.design.joints])
        self.hi = np.array([j.config.tau_m_max for j in self.design.joints])
        self.u = np.zeros(len(joints))
        self.status = np.zeros(len(joints), int)
        self.iterations = np.zeros(len(joints), int)
        #: when a list, every call appends its inputs (6, joints): the QPs the loop poses
        self.log: list[np.ndarray] | None = None

    def reset(self) -> None:
        if self.backend == "c":
            self.ctl.reset()
        elif self.backend == "twin":
            for t in self.twins:
                t.reset()

    def __call__(self, tau, tau_dot, tau_d, tau_d_dot, a_q_hat, theta_dot) -> np.ndarray:
        """``a_q_hat`` is the coupling -B q''_hat; a configured observer adds tau_f_hat itself."""
        if self.log is not None:
            self.log.append(np.array([tau, tau_dot, tau_d, tau_d_dot, a_q_hat, theta_dot], float))
        if self.backend == "c":
            tau_m, self.u, self.iterations, self.status = self.ctl.step_views(
                tau, tau_dot, tau_d, tau_d_dot, a_q_hat, theta_dot
            )
            return tau_m.astype(float)
        out = np.zeros(len(self.lo))
        for j, jd in enumerate(self.design.joints):
            if self.backend == "twin":
                tau_m, u, it, st = self.twins[j].step(
                    tau[j], tau_dot[j], tau_d[j], tau_d_dot[j], a_q_hat[j], theta_dot[j]
                )
            else:
                xd = [tau_d[j], tau_d_dot[j] if jd.uses_tau_d_dot else 0.0]
                moves = jd.solve_exact(
                    [tau[j], tau_dot[j]], xd, self.lo[j] + a_q_hat[j], self.hi[j] + a_q_hat[j]
                )
                u, it, st = moves[0], 0, 0
                tau_m = np.clip(u - a_q_hat[j], self.lo[j], self.hi[j])
            out[j], self.u[j], self.iterations[j], self.status[j] = tau_m, u, it, st
        return out


class FblController:
    """Feedback linearisation (4): u = tau + B K^-1 (tau_d'' - K_tau e - D_tau e'), tau_m = u - a_q_hat.

    ``saturated`` clips tau_m to the motor limits (the paper's saturated FBL).
    """

    def __init__(self, config: Config, saturated: bool, k_tau: np.ndarray, d_tau: np.ndarray):
        self.observers = None
        if config.observer_bandwidth_hz is not None:  # the same observer as the generated C, in double
            gain = 2.0 * np.pi * config.observer_bandwidth_hz
            f64 = np.dtype(np.float64)
            self.observers = [
                DobTwin(gain, config.control_period, j.motor_inertia, f64) for j in config.joints
            ]
        self.B = np.array([j.motor_inertia for j in config.joints])
        self.K = np.array([j.stiffness for j in config.joints])
        self.lo = np.array([j.tau_m_min for j in config.joints])
        self.hi = np.array([j.tau_m_max for j in config.joints])
        self.saturated = saturated
        self.k_tau = k_tau
        self.d_tau = d_tau
        self.u = np.zeros(len(config.joints))

    def reset(self) -> None:
        for ob in self.observers or ():
            ob.reset()

    def __call__(self, tau, tau_dot, tau_d, tau_d_dot, tau_d_ddot, a_q_hat, theta_dot) -> np.ndarray:
        if self.observers is not None:
            a_q_hat = a_q_hat + np.array(
                [ob.update(v) for ob, v in zip(self.observers, theta_dot, strict=True)]
            )
        e = tau - tau_d
        e_dot = tau_dot - tau_d_dot
        self.u = tau + (self.B / self.K) * (tau_d_ddot - self.k_tau * e - self.d_tau * e_dot)
        tau_m = self.u - a_q_hat
        if self.saturated:
            tau_m = np.clip(tau_m, self.lo, self.hi)
        for ob, tm, t in zip(self.observers or (), tau_m, tau, strict=False):
            ob.commit(tm, t)
        return tau_m
