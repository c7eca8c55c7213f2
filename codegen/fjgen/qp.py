"""Stage 3: the condensed QP of one joint, its gradient maps and the unconstrained law.

The QP is ``min_U  U' H U + G' U`` subject to ``u_lo <= U <= u_hi`` (eqs. 16-19), with
``G = G_x x_k + G_r x_d`` affine in the run-time data so the C side does only matrix-vector
products. ``x_d = (tau_d, tau_d')``.
"""

from __future__ import annotations

import numpy as np


def prediction_matrices(a_d: np.ndarray, b_d: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Stacked prediction ``X = F_x x_k + F_u U``, eqs. (9)-(11) of the paper.

    Returns ``F_x`` (2N x 2) with block j = ``A_d^(j+1)`` and ``F_u`` (2N x N), block lower
    triangular with block (j, i) = ``A_d^(j-i) B_d`` for i <= j.
    """
    n = a_d.shape[0]
    powers = [np.eye(n)]
    for _ in range(horizon):
        powers.append(a_d @ powers[-1])
    f_x = np.vstack(powers[1:])
    # column i holds A_d^(j-i) B_d in block row j >= i: the blocks of column 0, shifted down
    first = np.concatenate([(powers[k] @ b_d)[:, 0] for k in range(horizon)])
    f_u = np.zeros((n * horizon, horizon))
    for i in range(horizon):
        f_u[n * i :, i] = first[: n * (horizon - i)]
    return f_x, f_u


def blocking_matrix(blocking: tuple[int, ...]) -> np.ndarray:
    """Move-blocking matrix ``P`` (N x M) of eq. (15): move i is held for ``blocking[i]`` steps.

    For equal blocks this is ``kron(I_M, ones(N/M, 1))``; ``M = N`` gives ``P = I``.
    """
    horizon = sum(blocking)
    p = np.zeros((horizon, len(blocking)))
    row = 0
    for i, length in enumerate(blocking):
        p[row : row + length, i] = 1.0
        row += length
    return p


def state_weights(q_tau: float, q_tau_dot: float, horizon: int) -> np.ndarray:
    """``Qbar = diag(Q, ..., Q)`` with ``Q = diag(Q_tau, Q_tau_dot)`` (eq. 12)."""
    return np.diag(np.tile([q_tau, q_tau_dot], horizon))


def hessian(f_u: np.ndarray, qbar: np.ndarray, p: np.ndarray, r: float) -> np.ndarray:
    """``H = P' (R I + F_u' Qbar F_u) P``, eq. (18) of the paper (symmetrised)."""
    h = p.T @ (r * np.eye(f_u.shape[1]) + f_u.T @ qbar @ f_u) @ p
    return 0.5 * (h + h.T)


def gradient_maps(
    f_x: np.ndarray,
    f_u: np.ndarray,
    qbar: np.ndarray,
    p: np.ndarray,
    reference: str,
    offset_free: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Affine maps of eq. (19): ``G = 2 P' F_u' Qbar (F_x x_k - Rref) = G_x x_k + G_r x_d``.

    MCR: ``Rref = (1_N kron I_2) x_d`` (section 3.2); MNR: ``Rref = F_x x_d``, eq. (20), so
    ``G_r = -G_x``.

    ``offset_free`` (SPEC section 12): the gradient in the deviations ``U~ = U - tau_d 1_M`` of the
    moves from the input that holds tau_d at rest. Then ``X = F_x x + F_u P U~ + tau_d F_u 1_N``, so
    MCR's ``G_r`` gains ``2 P' F_u' Qbar F_u 1_N`` in its tau_d column. MNR's reference becomes
    ``r_j = x_ss + A_d^j (x_d - x_ss)``; since ``F_x x_ss + F_u 1_N tau_d = 1_N kron x_ss`` (x_ss is
    the steady state of u = tau_d) the extra terms cancel and ``G = G_x (x - x_d)`` is unchanged.
    """
    w = 2.0 * p.T @ f_u.T @ qbar
    g_x = w @ f_x
    if reference == "mnr":
        g_r = -g_x
    else:
        horizon = f_u.shape[1]
        g_r = -w @ np.kron(np.ones((horizon, 1)), np.eye(2))
        if offset_free:
            g_r[:, 0] += w @ f_u @ np.ones(horizon)
    return g_x, g_r


def unconstrained_maps(h: np.ndarray, g_x: np.ndarray, g_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whole unconstrained move vector ``U* = -1/2 H^-1 G = U_x x_k + U_r x_d`` (eq. 22)."""
    u_x = -0.5 * np.linalg.solve(h, g_x)
    u_r = -0.5 * np.linalg.solve(h, g_r)
    return u_x, u_r


def feedback_gains(
    u_x: np.ndarray, u_r: np.ndarray, offset_free: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """First move of the unconstrained law, eq. (23): ``u_k = -K_x x_k + K_c x_d``.

    ``K_x = e_1' H^-1 P' F_u' Qbar F_x = [k_tau, k_tau_dot]``; for MCR
    ``K_c = e_1' H^-1 P' F_u' Qbar (1_N kron I_2)``, for MNR ``K_c = K_x`` (SPEC section 5).

    ``offset_free``: ``u_x``, ``u_r`` map to the deviations ``U~ = U - tau_d 1``, and ``K_c`` is
    returned for the absolute input ``u_0 = u~_0 + tau_d``: it gains ``[1, 0]`` (MNR:
    ``K_c = K_x + [1, 0]``, SPEC section 12).
    """
    k_c = u_r[0].copy()
    if offset_free:
        k_c[0] += 1.0
    return -u_x[0].copy(), k_c


def equivalent_fbl_gains(k_x: np.ndarray, motor_inertia: float, stiffness: float) -> dict[str, float]:
    """Equivalent FBL gains of eq. (4) in both conventions of SPEC section 5.

    ``*_table2`` is the paper's Table 2 convention ``K_tau = (K/B) k_tau``; ``*_equivalent``
    gives identical error dynamics, ``K_tau = (K/B)(k_tau + 1)``. ``D_tau = (K/B) k_tau_dot`` in both.
    """
    w2 = stiffness / motor_inertia
    k_tau, k_tau_dot = float(k_x[0]), float(k_x[1])
    return {
        "k_tau": k_tau,
        "k_tau_dot": k_tau_dot,
        "K_tau_table2": w2 * k_tau,
        "D_tau_table2": w2 * k_tau_dot,
        "K_tau_equivalent": w2 * (k_tau + 1.0),
        "D_tau_equivalent": w2 * k_tau_dot,
    }
