"""The optimal (LQR) controller (Eq. 7) and the closed loop (Eq. 9).

``J = ½ ∫ (Xᵀ Q X + uᵀ R u) dt``, ``u = -R⁻¹ Bᵀ P X`` with ``Aᵀ P + P A - P B R⁻¹ Bᵀ P + Q = 0``
(CARE; the paper's text drops the ``Bᵀ``). A controller sampled at ``Δt`` uses the discrete
Riccati equation (DARE) of the pair discretized with zero-order hold, with the per-step
weights ``Q Δt``, ``R Δt`` (the DARE gain tends to the CARE gain as ``Δt → 0``).

The inputs are the enabled ``actuators`` (:func:`enabled_inputs`): the patch voltages (V) and
the joint motor torques ``τ_s, τ_e`` (N·m), columns of the plant's full command vector
``u = [e; τ_s, τ_e]`` (``Model.ss_with_torques``; a disabled input is held at 0).

Two orders of design:

- ``full``: the Riccati equation of the whole FE state (the paper);
- ``modal``: the Riccati equation of the first ``N`` modes (``modal_order``, default ``modes``)
  ``z = [η, η̇]``, ``η = Φ_Nᵀ M q``; the gain acts on the physical state through this modal
  filter, ``K_X = K_z blockdiag(Φ_Nᵀ M, Φ_Nᵀ M)``, so the closed loop is block-triangular in
  modal coordinates: the designed poles plus the untouched open-loop poles of the other modes.
  Those modes are still driven by the commands (spillover: on an undamped plant their energy
  only grows); solving on all modes with their energy weighted (``residual_weight``) avoids it.

Weights (in physical state coordinates, then projected for a modal design):

- ``identity``: ``Q = q I`` (the paper's ``Q = I`` with ``q = 1``);
- ``energy``: ``Xᵀ Q X = q Σ_i w_i (ω_i² η_i² + η̇_i²)``, twice the modal energy (J/kg·kg),
  ``w_i = 1`` for the first ``modes`` modes and ``residual_weight`` for the others:
  ``Q = q blockdiag(M Φ W Ω² Φᵀ M, M Φ W Φᵀ M)``;
- plus ``tip_weight_per_m2 CᵀC`` with ``C`` the tip position rows (X, Y of node 11), if set.

``R`` is diagonal: ``input_weight_per_v2`` (1/V²) for a patch, ``input_weight_per_n2m2``
(1/(N·m)²) for a motor, or with ``input_weight: auto`` one scale per kind chosen so that the
configured run never saturates (:func:`auto_input_weights`).

A gain is used sampled (zero-order hold at ``dt``) on the full plant: :func:`design_lqr` refuses
one whose ``Φ - Γ0 K_full`` has a pole beyond ``|z| = 1 +`` :data:`SAMPLED_RADIUS_TOLERANCE`.
"""
from __future__ import annotations

import dataclasses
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

SAMPLED_RADIUS_TOLERANCE = 1e-9
"""How far above 1 the sampled full-plant spectral radius may be and still count as ``|z| = 1``.

A modal design leaves the other modes of the undamped plant exactly on the unit circle
(block-triangular closed loop); the exponential and the eigensolver put them at ``|z| - 1``
of 1e-14 to 1e-13 on the shipped testbeds (printed and realistic, 6 or 12 modes, patches or
hybrid). The paper's weights at 1 ms are at +1.4e-6 (MODEL.md section 4). The tolerance sits
four decades above the first and three below the second."""

AUTO_BAND = (0.99, 1.0)
"""``auto`` input weights: the peak command of each actuator kind ends in this fraction of its limit."""


@dataclass(frozen=True)
class Inputs:
    """The enabled inputs of a configuration, a subset of the plant's full command vector
    ``u = [patch voltages (V, piezo.elements order); τ_s, τ_e (N·m)]``."""

    names: tuple[str, ...]
    columns: np.ndarray  # indices into the full command vector
    limits: np.ndarray  # per enabled input: V for a patch, N·m for a motor
    kinds: tuple[str, ...]  # "patches" or "motors", per enabled input
    n_full: int


def enabled_inputs(model: Model) -> Inputs:
    """The inputs ``actuators`` enables, in the order of the full command vector."""
    act = model.config.actuators
    names_full = model.ss_with_torques.input_names
    n_p = model.n_patches
    names, cols, lims, kinds = [], [], [], []
    if act.patches.enabled:
        for j in range(n_p):
            names.append(names_full[j]); cols.append(j); lims.append(act.patches.voltage_limit_v); kinds.append("patches")
    for j, motor in enumerate((act.shoulder, act.elbow)):
        if motor.enabled:
            names.append(names_full[n_p + j]); cols.append(n_p + j); lims.append(motor.torque_limit_nm); kinds.append("motors")
    return Inputs(tuple(names), np.array(cols, dtype=int), np.array(lims, dtype=float), tuple(kinds), len(names_full))


@dataclass(frozen=True)
class LqrDesign:
    """A designed gain and what is known about it.

    ``K`` (``len(input_names) x 2n``, V or N·m per state unit) acts on the physical state:
    ``u = -K X`` over the enabled inputs ``input_names``; ``input_columns`` places them in the
    plant's full command vector (``n_inputs`` long: patch voltages, then ``τ_s, τ_e``; the
    disabled ones held at 0). ``limits`` is the clamp of each enabled input. ``residual`` is the
    relative Riccati residual; ``poles`` the design system's closed-loop poles (continuous: ``s``;
    discrete: ``z``); ``sampled_radius`` the spectral radius of ``Φ - Γ0 K_full`` on the full
    plant at ``dt`` (zero-order hold); ``input_weights`` the ``R`` per actuator kind (1/V², 1/(N·m)²),
    chosen by ``auto`` or fixed; ``seconds`` the design time.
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
    input_names: tuple[str, ...]
    input_columns: np.ndarray
    limits: np.ndarray
    n_inputs: int
    n_patches: int
    input_weights: dict
    sampled_radius: float = float("nan")

    @property
    def K_full(self) -> np.ndarray:
        """The gain over the full command vector (zero rows for disabled inputs)."""
        k = np.zeros((self.n_inputs, self.K.shape[1]))
        k[self.input_columns] = self.K
        return k

    @property
    def full_limits(self) -> np.ndarray:
        """The clamp of every entry of the full command vector (0 for a disabled input)."""
        lim = np.zeros(self.n_inputs)
        lim[self.input_columns] = self.limits
        return lim

    @property
    def patch_rows(self) -> np.ndarray:
        return np.flatnonzero(self.input_columns < self.n_patches)

    @property
    def voltage_limit(self) -> float:
        """The patches' voltage limit (V); 0 if the patches are disabled."""
        rows = self.patch_rows
        return float(self.limits[rows[0]]) if rows.size else 0.0

    def commands(self, x: np.ndarray) -> np.ndarray:
        """The full clipped command vector ``[e (V); τ_s, τ_e (N·m)]`` for state ``X``."""
        u = np.zeros(self.n_inputs)
        u[self.input_columns] = np.clip(-self.K @ x, -self.limits, self.limits)
        return u

    def voltages(self, x: np.ndarray) -> np.ndarray:
        """``e = clip(-K_e X, ±voltage_limit)`` (V), the patch part (zeros if the patches are disabled)."""
        rows = self.patch_rows
        if rows.size == 0:
            return np.zeros(self.n_patches)
        lim = self.voltage_limit
        return np.clip(-self.K[rows] @ x, -lim, lim)

    def torques(self, x: np.ndarray) -> np.ndarray:
        """``[τ_s, τ_e]`` (N·m), clipped (zeros for a disabled motor)."""
        return self.commands(x)[self.n_patches :]


def weights(model: Model, ctrl: ControllerConfig, input_weights: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Physical-coordinate ``Q`` (``2n x 2n``) and ``R`` (over the enabled inputs) of a controller
    config (plus ``tip_weight_per_m2 CᵀC`` with ``C`` the tip position rows, if set); ``input_weights`` (``{"patches": 1/V², "motors": 1/(N·m)²}``) overrides the fixed ones."""
    n = model.arm.n_dof
    if ctrl.weights == "identity":
        q = ctrl.state_weight * np.eye(2 * n)
    else:
        nm = _mode_count(model, ctrl)
        wm = np.full(n, ctrl.residual_weight)
        wm[:nm] = 1.0
        kept = n if ctrl.residual_weight > 0 else nm  # the weighted modes only
        mphi = model.arm.system.M @ model.modes.shapes[:, :kept]
        q = np.zeros((2 * n, 2 * n))
        q[:n, :n] = mphi @ np.diag(wm[:kept] * model.modes.omega[:kept] ** 2) @ mphi.T  # wm = 1: exact
        q[n:, n:] = (mphi * wm[:kept]) @ mphi.T if ctrl.residual_weight > 0 else mphi @ mphi.T
        q = 0.5 * ctrl.state_weight * (q + q.T)
    if ctrl.tip_weight_per_m2 > 0:
        c_tip = model.arm.tip_output()[0][:2]  # X, Y of node 11 from the state
        q = q + ctrl.tip_weight_per_m2 * (c_tip.T @ c_tip)
    w = input_weights or fixed_input_weights(ctrl)
    inputs = enabled_inputs(model)
    return q, np.diag([w[k] for k in inputs.kinds])


def fixed_input_weights(ctrl: ControllerConfig) -> dict:
    return {"patches": ctrl.input_weight_per_v2, "motors": ctrl.input_weight_per_n2m2}


def _mode_count(model: Model, ctrl: ControllerConfig) -> int:
    n = model.arm.n_dof
    if ctrl.modes > n:
        raise ConfigError(f"controller.modes: {ctrl.modes} is not allowed (allowed: 1 to {n}, the model's DOF count)")
    return ctrl.modes


def _design_mode_count(model: Model, ctrl: ControllerConfig) -> int:
    """Modes the modal Riccati equation is solved on: ``modal_order``, or ``modes`` if 0."""
    nm = ctrl.modal_order or ctrl.modes
    if nm > model.arm.n_dof:
        raise ConfigError(f"controller.modal_order: {nm} is not allowed (allowed: 1 to {model.arm.n_dof}, the model's DOF count)")
    return nm


def _columns(mat: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``mat[:, cols]``, as a slice when the columns are contiguous (a patches-only design then
    forms the very products of the patches-only model, to the last bit)."""
    if cols.size and np.array_equal(cols, np.arange(cols[0], cols[0] + cols.size)):
        return mat[:, cols[0] : cols[0] + cols.size]
    return mat[:, cols]


def _input_words(model: Model) -> str:
    kinds = set(enabled_inputs(model).kinds)
    return {frozenset({"patches"}): "the patches", frozenset({"motors"}): "the joint motors"}.get(
        frozenset(kinds), "the patches and joint motors")


def _input_loads(model: Model) -> np.ndarray:
    """The generalized load matrix of the enabled inputs (``n x m``)."""
    return _columns(model.arm.system.F, enabled_inputs(model).columns)


def _relative_residual(res: np.ndarray, *terms: np.ndarray) -> float:
    scale = sum(float(np.linalg.norm(t)) for t in terms)
    return float(np.linalg.norm(res)) / max(scale, 1e-300)


def _reachability_hint(model: Model, nm: int) -> str:
    """Name the mode the patches reach least (relative modal input), for error messages."""
    phi = model.modes.shapes[:, :nm]
    b = np.linalg.norm(phi.T @ _input_loads(model), axis=1)
    i = int(np.argmin(b / max(b.max(), 1e-300)))
    return (f"mode {i + 1} ({model.modes.frequencies_hz[i]:.4g} Hz) is the least reachable from {_input_words(model)} "
            f"(modal input {b[i] / max(b.max(), 1e-300):.2e} of the largest)")


UNREACHABLE = 1e-8  # relative modal input below which a mode counts as not reachable


def _refuse_unreachable_undamped_modes(model: Model, nm: int) -> None:
    """No stabilizing Riccati solution exists when an undamped design mode has no modal input
    (e.g. a rigid rotation the internal patch moments cannot change): say so plainly."""
    phi = model.modes.shapes[:, :nm]
    b = np.linalg.norm(phi.T @ _input_loads(model), axis=1)
    rel = b / max(b.max(), 1e-300)
    modal_c = np.einsum("ij,ij->j", phi, model.C @ phi)
    for i in np.flatnonzero((rel < UNREACHABLE) & (modal_c <= 0)):
        raise DesignError(
            f"LQR design impossible: mode {i + 1} ({model.modes.frequencies_hz[i]:.4g} Hz) is undamped and not "
            f"reachable from {_input_words(model)} (modal input {rel[i]:.1e} of the largest); likely cause: a free joint "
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


def design_system(model: Model, ctrl: ControllerConfig, input_weights: dict | None = None) -> DesignSystem:
    """The design pair of a controller configuration (full state, or the first N modes), over the
    enabled inputs."""
    q_phys, r = weights(model, ctrl, input_weights)
    cols = enabled_inputs(model).columns
    if ctrl.order == "full":
        return DesignSystem(model.ss.A, _columns(model.ss_with_torques.B, cols), q_phys, r, None)
    n = model.arm.n_dof
    nm = _design_mode_count(model, ctrl)
    phi = model.modes.shapes[:, :nm]
    psi = np.zeros((2 * n, 2 * nm))
    psi[:n, :nm] = phi
    psi[n:, nm:] = phi
    a = np.block([
        [np.zeros((nm, nm)), np.eye(nm)],
        [-np.diag(model.modes.omega[:nm] ** 2), -phi.T @ model.C @ phi],
    ])
    b = np.vstack([np.zeros((nm, cols.size)), phi.T @ _columns(model.arm.system.F, cols)])
    filt = np.zeros((2 * nm, 2 * n))
    phi_m = phi.T @ model.arm.system.M
    filt[:nm, :n] = phi_m
    filt[nm:, n:] = phi_m
    q = psi.T @ q_phys @ psi
    return DesignSystem(a, b, 0.5 * (q + q.T), r, filt)


def design_lqr(model: Model, ctrl: ControllerConfig | None = None, *, sampled: bool = True) -> LqrDesign:
    """Design the configured LQR gain over the enabled inputs; :class:`DesignError` if it fails.

    ``controller.input_weight: auto`` chooses ``R`` with :func:`auto_input_weights`. With
    ``sampled`` (the ROS stack, :func:`~.simulate.simulate_sampled`) a gain whose sampled loop
    on the full plant is unstable is refused (:func:`check_sampled_loop`); ``sampled=False``
    keeps it for the continuous loop (Eq. 9, :func:`~.simulate.simulate_continuous`).
    """
    ctrl = ctrl or model.config.controller
    t0 = time.perf_counter()
    if ctrl.input_weight == "auto":
        design = auto_input_weights(model, ctrl)
    else:
        design = _design(model, ctrl, fixed_input_weights(ctrl))
    radius = sampled_radius(model, design.K_full, ctrl.dt_s)
    design = dataclasses.replace(design, sampled_radius=radius, seconds=time.perf_counter() - t0)
    if sampled:
        check_sampled_loop(model, design)
    return design


def _design(model: Model, ctrl: ControllerConfig, input_weights: dict) -> LqrDesign:
    t0 = time.perf_counter()
    ds = design_system(model, ctrl, input_weights)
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
        raise DesignError(f"LQR design failed: {exc}; likely cause: {hint} -- an undamped mode the inputs "
                          f"cannot reach makes the Riccati equation unsolvable (try controller.order: modal with fewer "
                          f"modes, or damping)") from None
    if not np.isfinite(residual) or residual > RESIDUAL_LIMIT:
        raise DesignError(f"LQR design is ill-conditioned: relative Riccati residual {residual:.2e} > {RESIDUAL_LIMIT:g}; "
                          f"likely cause: {hint}, or stiff joint modes at {model.modes.frequencies_hz[-1]:.4g} Hz "
                          f"(try controller.order: modal)")
    if not stable:
        raise DesignError(f"LQR design gave an unstable closed loop; likely cause: {hint}")
    k_phys = k if filt is None else k @ filt
    inputs = enabled_inputs(model)
    used = {kind: float(input_weights[kind]) for kind in dict.fromkeys(inputs.kinds)}
    return LqrDesign(
        K=k_phys, P=p, Q=q, R=r, order=ctrl.order, design=ctrl.design, dt=ctrl.dt_s, residual=residual,
        poles=poles, seconds=time.perf_counter() - t0, input_names=inputs.names, input_columns=inputs.columns,
        limits=inputs.limits, n_inputs=inputs.n_full, n_patches=model.n_patches, input_weights=used,
    )


def sampled_loop(model: Model, K_full: np.ndarray, dt: float) -> np.ndarray:
    """``Φ - Γ0 K_full``: the sampled closed loop on the full plant (every FE mode, every input,
    zero-order hold at ``dt``)."""
    disc = model.discrete(dt, with_torques=True)
    return disc.Phi - disc.Gamma0 @ K_full


def sampled_radius(model: Model, K_full: np.ndarray, dt: float) -> float:
    """Spectral radius of :func:`sampled_loop`."""
    return float(np.max(np.abs(np.linalg.eigvals(sampled_loop(model, K_full, dt)))))


def name_poles(model: Model, poles: np.ndarray, dt: float) -> str:
    """The frequencies (Hz) of the open-loop modes that sampled poles sit next to, as a short list.

    Above Nyquist the angle of ``z`` is aliased; the mode's own frequency is what a user can find
    in the model (``piezoarm modes``)."""
    z_open = np.exp(1j * model.modes.omega * dt)
    nearest = [int(np.argmin(np.minimum(np.abs(z_open - p), np.abs(np.conj(z_open) - p)))) for p in poles]
    hz = np.unique(np.round(model.modes.frequencies_hz[nearest], 4))
    return ", ".join(f"{f:.4g}" for f in hz[:8]) + (" ..." if hz.size > 8 else "")


def check_sampled_loop(model: Model, design: LqrDesign) -> None:
    """Refuse a gain whose sampled full-plant loop has a pole outside ``|z| = 1 +``
    :data:`SAMPLED_RADIUS_TOLERANCE`, naming the unstable frequencies (Hz)."""
    z = np.linalg.eigvals(sampled_loop(model, design.K_full, design.dt))
    bad = z[np.abs(z) > 1 + SAMPLED_RADIUS_TOLERANCE]
    if bad.size == 0:
        return
    names = name_poles(model, bad, design.dt)
    raise DesignError(
        f"LQR design refused: the sampled loop at dt {design.dt:g} s is unstable on the full plant (spectral radius "
        f"1 + {np.max(np.abs(bad)) - 1:.2g}, poles at {names} Hz; |z| <= 1 + {SAMPLED_RADIUS_TOLERANCE:g} allowed); "
        f"use controller.design: discrete, or order modal, or the continuous loop (simulate_continuous)")


AUTO_ROUNDS = 8
AUTO_STEPS = 40


def _peaks(model: Model, design: LqrDesign, duration: float) -> dict:
    """Peak |command| per actuator kind of the unclipped sampled loop of the configured disturbance."""
    from .simulate import simulate_sampled

    key = (id(model), duration, tuple(sorted(design.input_weights.items())))
    if key in _PEAK_CACHE:
        return _PEAK_CACHE[key]
    peaks = _peaks_uncached(model, design, duration, simulate_sampled)
    _PEAK_CACHE[key] = peaks
    return peaks


_PEAK_CACHE: dict = {}  # one auto search's evaluations, cleared by auto_input_weights


def _peaks_uncached(model: Model, design: LqrDesign, duration: float, simulate_sampled) -> dict:
    free = dataclasses.replace(design, limits=np.full_like(design.limits, np.inf))
    run = simulate_sampled(model, free, duration=duration, dt=design.dt)
    u = run.commands[:, design.input_columns]
    kinds = np.array(enabled_inputs(model).kinds)
    return {kind: float(np.max(np.abs(u[:, kinds == kind]))) for kind in dict.fromkeys(kinds)}


def auto_input_weights(model: Model, ctrl: ControllerConfig) -> LqrDesign:
    """``R`` by bisection: one scale per actuator kind (patches, motors) so that the peak command of
    each kind in the sampled closed loop of the configured run (disturbance and duration of
    ``simulation``, unclipped, at ``controller.dt_s``) is within :data:`AUTO_BAND` of its limit:
    the loop never saturates on the design case.

    The peak falls as ``R`` grows (``K ~ R^-1/2`` for a cheap control); each kind is bisected in
    ``log R`` with the others held, the kinds in turn until all are in the band. The search
    simulates the first ``min(duration, 10 s)`` where the peak sits early and checks the whole
    duration at the end (redoing the search on it when a later peak is out of the band).
    """
    _PEAK_CACHE.clear()
    try:
        return _auto_input_weights(model, ctrl)
    finally:
        _PEAK_CACHE.clear()


def _auto_input_weights(model: Model, ctrl: ControllerConfig) -> LqrDesign:
    if not np.any(model.arm.initial_state()):
        raise DesignError("controller.input_weight auto: the configured run starts at rest (simulation."
                          "initial_deformation none), so no peak command to fit; set a disturbance or input_weight: fixed")
    inputs = enabled_inputs(model)
    limit = {kind: float(inputs.limits[list(inputs.kinds).index(kind)]) for kind in dict.fromkeys(inputs.kinds)}
    w = {k: v for k, v in fixed_input_weights(ctrl).items() if k in limit}
    full = model.config.simulation.duration_s
    horizon = min(full, 10.0)
    lo_f, hi_f = AUTO_BAND

    def within(peaks: dict) -> bool:
        return all(lo_f * limit[k] <= peaks[k] <= hi_f * limit[k] for k in limit)

    for duration in dict.fromkeys((horizon, full)):
        for _ in range(AUTO_ROUNDS):
            for kind in limit:
                w[kind] = _bisect(model, ctrl, w, kind, limit[kind], duration)
            design = _design(model, ctrl, w)
            peaks = _peaks(model, design, duration)
            if within(peaks):
                break
        design = _design(model, ctrl, w)
        if duration == full or within(_peaks(model, design, full)):
            break
    peaks = _peaks(model, design, full)
    if not within(peaks):
        got = ", ".join(f"{k} {peaks[k]:.4g} of {limit[k]:g}" for k in limit)
        raise DesignError(f"controller.input_weight auto: no weights put every peak command within "
                          f"{lo_f:g}-{hi_f:g} of its limit ({got}); use input_weight: fixed")
    return design


def _bisect(model: Model, ctrl: ControllerConfig, w: dict, kind: str, limit: float, duration: float) -> float:
    """The weight of ``kind`` (others held) whose peak command is within :data:`AUTO_BAND` of ``limit``.

    A bracketing search in ``x = log10 R`` on ``f(x) = log(peak / target)`` (``target`` the middle
    of the band): the bracket is found by steps extrapolated with the cheap-control slope
    (``peak ~ R^-1/2``), then shrunk by false position with the Illinois halving (a bisection
    that uses the values; it keeps the bracket and converges in a few Riccati solves). A peak
    that stops growing as ``R`` falls is bounded: the cheapest ``R`` tried is returned.
    """
    lo_f, hi_f = AUTO_BAND
    target = 0.5 * (lo_f + hi_f) * limit

    def f(x: float) -> float:
        p = _peaks(model, _design(model, ctrl, {**w, kind: 10.0 ** x}), duration)[kind]
        return float(np.log(max(p, 1e-300) / target))

    tol = float(np.log(hi_f / lo_f)) / 2  # |f| within this: the peak is in the band
    x0 = float(np.log10(w[kind]))
    f0 = f(x0)
    if abs(f0) <= tol:
        return w[kind]
    a, fa = x0, f0
    slope = -0.5 * np.log(10.0)  # d f / d x of a cheap control, peak ~ R^-1/2
    for _ in range(AUTO_STEPS):
        step = float(np.clip(-fa / slope * 1.2, -3.0, 3.0))  # overshoot a little to bracket
        if abs(step) < 0.05:
            step = 0.05 if fa > 0 else -0.05
        b = a + step
        fb = f(b)
        if fb != fa and (fb - fa) / (b - a) < 0:
            slope = (fb - fa) / (b - a)
        if abs(fb) <= tol:
            return 10.0 ** b
        if (fb > 0) != (fa > 0):
            break
        if fa < 0 and fb <= fa + 1e-3:  # cheaper control no longer raises the peak: it is bounded
            return 10.0 ** a
        a, fa = b, fb
    else:
        return 10.0 ** a
    side = 0
    for _ in range(AUTO_STEPS):
        x = b - fb * (b - a) / (fb - fa)
        fx = f(x)
        if abs(fx) <= tol:
            return 10.0 ** x
        if (fx > 0) == (fb > 0):
            b, fb = x, fx
            if side == -1:
                fa *= 0.5
            side = -1
        else:
            a, fa = b, fb
            b, fb = x, fx
            side = 1
    return 10.0 ** (a if fa < 0 else b)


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
