"""The optimal (LQR) controller (Eq. 7) and the closed loop (Eq. 9).

``J = ½ ∫ (Xᵀ Q X + uᵀ R u) dt``, ``u = -R⁻¹ Bᵀ P X`` with ``Aᵀ P + P A - P B R⁻¹ Bᵀ P + Q = 0``
(CARE; the paper's text drops the ``Bᵀ``). A controller sampled at ``Δt`` uses the discrete
Riccati equation (DARE) of the pair discretized with zero-order hold, with the per-step
weights ``Q Δt``, ``R Δt`` (the DARE gain tends to the CARE gain as ``Δt → 0``).

Two orders of design:

- ``full``: the Riccati equation of the whole FE state (the paper);
- ``modal``: the Riccati equation of the first ``N`` modes ``z = [η, η̇]``, ``η = Φ_Nᵀ M q``;
  the gain acts on the physical state through this modal filter,
  ``K_X = K_z blockdiag(Φ_Nᵀ M, Φ_Nᵀ M)``, so the closed loop is block-triangular in modal
  coordinates: the designed poles plus the untouched open-loop poles of the other modes.

Weights (in physical state coordinates, then projected for a modal design):

- ``identity``: ``Q = q I`` (the paper's ``Q = I`` with ``q = 1``);
- ``energy``: ``Xᵀ Q X = q Σ_{i≤N} (ω_i² η_i² + η̇_i²)``, twice the modal energy (J/kg·kg) of
  the first ``N`` modes: ``Q = q blockdiag(M Φ_N Ω_N² Φ_Nᵀ M, M Φ_N Φ_Nᵀ M)``.

``R = r I`` in 1/V².
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import ConfigError, DesignError
from .config import ControllerConfig
from .model import Model
from .statespace import discretize

RESIDUAL_LIMIT = 1e-6


@dataclass(frozen=True)
class LqrDesign:
    """A designed gain and what is known about it.

    ``K`` (``n_patches x 2n``, V per state unit) acts on the physical state: ``u = -K X``.
    ``residual`` is the relative Riccati residual; ``poles`` the design system's closed-loop
    poles (continuous: ``s``; discrete: ``z``); ``seconds`` the design time.
    """

    K: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    order: str
    design: str
    dt: float
    residual: float
    poles: np.ndarray
    seconds: float
    voltage_limit: float

    def voltages(self, x: np.ndarray) -> np.ndarray:
        """``u = clip(-K X, ±voltage_limit)`` (V)."""
        return np.clip(-self.K @ x, -self.voltage_limit, self.voltage_limit)


def weights(model: Model, ctrl: ControllerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Physical-coordinate ``Q`` (``2n x 2n``) and ``R`` (``m x m``) of a controller config."""
    n = model.arm.n_dof
    if ctrl.weights == "identity":
        q = ctrl.state_weight * np.eye(2 * n)
    else:
        nm = _mode_count(model, ctrl)
        mphi = model.arm.system.M @ model.modes.shapes[:, :nm]
        q = np.zeros((2 * n, 2 * n))
        q[:n, :n] = mphi @ np.diag(model.modes.omega[:nm] ** 2) @ mphi.T
        q[n:, n:] = mphi @ mphi.T
        q = 0.5 * ctrl.state_weight * (q + q.T)
    return q, ctrl.input_weight_per_v2 * np.eye(model.n_patches)


def _mode_count(model: Model, ctrl: ControllerConfig) -> int:
    n = model.arm.n_dof
    if ctrl.modes > n:
        raise ConfigError(f"controller.modes: {ctrl.modes} is not allowed (allowed: 1 to {n}, the model's DOF count)")
    return ctrl.modes


def _relative_residual(res: np.ndarray, *terms: np.ndarray) -> float:
    scale = sum(float(np.linalg.norm(t)) for t in terms)
    return float(np.linalg.norm(res)) / max(scale, 1e-300)


def _reachability_hint(model: Model, nm: int) -> str:
    """Name the mode the patches reach least (relative modal input), for error messages."""
    phi = model.modes.shapes[:, :nm]
    b = np.linalg.norm(phi.T @ model.arm.system.F[:, : model.n_patches], axis=1)
    i = int(np.argmin(b / max(b.max(), 1e-300)))
    return (f"mode {i + 1} ({model.modes.frequencies_hz[i]:.4g} Hz) is the least reachable from the patches "
            f"(modal input {b[i] / max(b.max(), 1e-300):.2e} of the largest)")


UNREACHABLE = 1e-8  # relative modal input below which a mode counts as not reachable


def _refuse_unreachable_undamped_modes(model: Model, nm: int) -> None:
    """No stabilizing Riccati solution exists when an undamped design mode has no modal input
    (e.g. a rigid rotation the internal patch moments cannot change): say so plainly."""
    phi = model.modes.shapes[:, :nm]
    b = np.linalg.norm(phi.T @ model.arm.system.F[:, : model.n_patches], axis=1)
    rel = b / max(b.max(), 1e-300)
    modal_c = np.einsum("ij,ij->j", phi, model.C @ phi)
    for i in np.flatnonzero((rel < UNREACHABLE) & (modal_c <= 0)):
        raise DesignError(
            f"LQR design impossible: mode {i + 1} ({model.modes.frequencies_hz[i]:.4g} Hz) is undamped and not "
            f"reachable from the patches (modal input {rel[i]:.1e} of the largest); likely cause: a free joint "
            f"(k_theta = 0) makes a rigid-body mode the patches' internal moments cannot move; give the joint "
            f"stiffness, add damping, or design on fewer modes (controller.order: modal)")


def _riccati(solver, name: str, *args: np.ndarray) -> np.ndarray:
    """Run a scipy Riccati solver; any failure or ill-conditioning warning is a DesignError."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", sla.LinAlgWarning)
        try:
            p = solver(*args)
        except (np.linalg.LinAlgError, ValueError, sla.LinAlgWarning) as exc:
            raise DesignError(f"{name} Riccati equation failed ({exc})") from None
    return 0.5 * (p + p.T)


def care(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Solve the CARE; return ``(P, K = R⁻¹ Bᵀ P, relative residual)``. Raises :class:`DesignError`."""
    p = _riccati(sla.solve_continuous_are, "continuous", A, B, Q, R)
    k = np.linalg.solve(R, B.T @ p)
    pb = p @ B
    res = A.T @ p + p @ A - pb @ k + Q
    return p, k, _relative_residual(res, A.T @ p, p @ A, pb @ k, Q)


def dare(Phi: np.ndarray, G: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Solve the DARE; return ``(P, K = (R + Gᵀ P G)⁻¹ Gᵀ P Φ, relative residual)``."""
    p = _riccati(sla.solve_discrete_are, "discrete", Phi, G, Q, R)
    gp = G.T @ p
    k = np.linalg.solve(R + gp @ G, gp @ Phi)
    ptg_k = (Phi.T @ p @ G) @ k
    res = Phi.T @ p @ Phi - p - ptg_k + Q
    return p, k, _relative_residual(res, Phi.T @ p @ Phi, p, ptg_k, Q)


@dataclass(frozen=True)
class DesignSystem:
    """The pair the Riccati equation is solved for: ``ż = A z + B u`` with weights ``Q, R``;
    ``z = F X`` (``F`` the modal filter, or None for the full state ``z = X``)."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    F: np.ndarray | None


def design_system(model: Model, ctrl: ControllerConfig) -> DesignSystem:
    """The design pair of a controller configuration (full state, or the first N modes)."""
    q_phys, r = weights(model, ctrl)
    if ctrl.order == "full":
        return DesignSystem(model.ss.A, model.ss.B, q_phys, r, None)
    n = model.arm.n_dof
    nm = _mode_count(model, ctrl)
    phi = model.modes.shapes[:, :nm]
    psi = np.zeros((2 * n, 2 * nm))
    psi[:n, :nm] = phi
    psi[n:, nm:] = phi
    a = np.block([
        [np.zeros((nm, nm)), np.eye(nm)],
        [-np.diag(model.modes.omega[:nm] ** 2), -phi.T @ model.C @ phi],
    ])
    b = np.vstack([np.zeros((nm, model.n_patches)), phi.T @ model.arm.system.F[:, : model.n_patches]])
    filt = np.zeros((2 * nm, 2 * n))
    phi_m = phi.T @ model.arm.system.M
    filt[:nm, :n] = phi_m
    filt[nm:, n:] = phi_m
    q = psi.T @ q_phys @ psi
    return DesignSystem(a, b, 0.5 * (q + q.T), r, filt)


def design_lqr(model: Model, ctrl: ControllerConfig | None = None) -> LqrDesign:
    """Design the configured LQR gain for the patch voltages; :class:`DesignError` if it fails."""
    ctrl = ctrl or model.config.controller
    t0 = time.perf_counter()
    ds = design_system(model, ctrl)
    a, b, q, r, filt = ds.A, ds.B, ds.Q, ds.R, ds.F
    nm = model.arm.n_dof if filt is None else filt.shape[0] // 2
    _refuse_unreachable_undamped_modes(model, nm)
    hint = _reachability_hint(model, nm)
    try:
        if ctrl.design == "continuous":
            p, k, residual = care(a, b, q, r)
            poles = np.linalg.eigvals(a - b @ k)
            stable = bool(np.all(poles.real < 0))
        else:
            disc = discretize(a, b, ctrl.dt_s)
            p, k, residual = dare(disc.Phi, disc.Gamma0, q * ctrl.dt_s, r * ctrl.dt_s)
            poles = np.linalg.eigvals(disc.Phi - disc.Gamma0 @ k)
            stable = bool(np.all(np.abs(poles) < 1))
    except DesignError as exc:
        raise DesignError(f"LQR design failed: {exc}; likely cause: {hint} -- an undamped mode the patches "
                          f"cannot reach makes the Riccati equation unsolvable (try controller.order: modal with fewer "
                          f"modes, or damping)") from None
    if not np.isfinite(residual) or residual > RESIDUAL_LIMIT:
        raise DesignError(f"LQR design is ill-conditioned: relative Riccati residual {residual:.2e} > {RESIDUAL_LIMIT:g}; "
                          f"likely cause: {hint}, or stiff joint modes at {model.modes.frequencies_hz[-1]:.4g} Hz "
                          f"(try controller.order: modal)")
    if not stable:
        raise DesignError(f"LQR design gave an unstable closed loop; likely cause: {hint}")
    k_phys = k if filt is None else k @ filt
    return LqrDesign(
        K=k_phys, P=p, Q=q, R=r, order=ctrl.order, design=ctrl.design, dt=ctrl.dt_s, residual=residual,
        poles=poles, seconds=time.perf_counter() - t0, voltage_limit=ctrl.voltage_limit_v,
    )


def closed_loop_matrix(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``Ā = A - B K`` (Eq. 9, with ``K = R⁻¹ Bᵀ P``)."""
    return A - B @ K


def damping_ratios(eigs: np.ndarray, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(frequency Hz, damping ratio)`` of poles (``s``, or ``z`` sampled at ``dt``), one per
    conjugate pair, ascending in frequency."""
    s = np.log(eigs.astype(complex)) / dt if dt else eigs.astype(complex)
    s = s[s.imag >= 0]
    wn = np.abs(s)
    zeta = np.where(wn > 0, -s.real / np.where(wn > 0, wn, 1), 1.0)
    order = np.argsort(wn)
    return wn[order] / (2 * np.pi), zeta[order]
