"""Stage 2: the linear torque dynamics of one elastic joint and its ZOH discretisation."""

from __future__ import annotations

import numpy as np
import scipy.linalg


def torque_dynamics(motor_inertia: float, stiffness: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous torque model ``x' = A_c x + B_c u`` with ``x = [tau, tau']``.

    Eqs. (3), (5), (7), (8) of the paper: after the pre-compensation (5) the joint torque obeys
    ``B K^-1 tau'' + tau = u`` (SPEC section 1 corrects the order of eq. 3).

    Returns
    -------
    A_c : (2, 2) ndarray
    B_c : (2, 1) ndarray
    """
    w2 = stiffness / motor_inertia
    a_c = np.array([[0.0, 1.0], [-w2, 0.0]])
    b_c = np.array([[0.0], [w2]])
    return a_c, b_c


def discretize_zoh(a_c: np.ndarray, b_c: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation, eqs. (7)-(8) of the paper.

    ``A_d = expm(A_c T)`` and ``B_d = int_0^T expm(A_c s) ds B_c``, both from one ``expm`` of the
    augmented matrix ``[[A_c, B_c], [0, 0]] T``.
    """
    n, m = b_c.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a_c
    aug[:n, n:] = b_c
    phi = scipy.linalg.expm(aug * dt)
    return phi[:n, :n].copy(), phi[:n, n:].copy()
