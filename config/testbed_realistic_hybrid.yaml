# The NASA testbed with realistic moduli: the printed E_b = 7.6e8 and E_p = 6.3e8 N/m^2 are
# about 100x below aluminium and PZT (very likely a lost exponent). Everything else is as in
# testbed.yaml (see the sources and assumptions there). With both moduli scaled alike D is
# unchanged, every frequency scales by sqrt(100) = 10 and c_p by 100.
arm:
  upper_arm: {length_m: 2.74, angle_deg: 60.0}
  forearm: {length_m: 2.74, angle_deg: 30.0}   # ASSUMPTION: +30 deg, see testbed.yaml
  refine: 1
beam:
  youngs_modulus_pa: 7.0e10     # aluminium
  density_kg_m3: 2840.0
  width_m: 0.076
  thickness_m: 0.0627
  second_moment_m4: 1.562e-6
piezo:
  youngs_modulus_pa: 6.3e10     # PZT (PZT-5A: ~61-66 GPa)
  thickness_m: 0.003
  charge_constant_m_per_v: 5.3e-10
  elements: [2, 4, 6, 8, 10]
  density_kg_m3: 0.0            # kept 0 so the link mass stays the printed one
  axial_force: false
actuators:
  # The inputs the controller drives. The plant's command vector is always
  # [patch voltages (V, piezo.elements order); tau_s, tau_e (N m)]; disabled inputs are held at 0.
  patches:
    enabled: true
    voltage_limit_v: 1000.0   # ASSUMPTION: +-1 kV on a 3 mm PZT layer (0.33 kV/mm, a bipolar field below depoling)
  # The paper: "the shoulder joint and elbow joint are independently driven by individual actuators, the
  # control moments tau_s and tau_e act on the revolute joints S and E". Off in the paper's case.
  # ASSUMPTION: the paper gives no motor rating; +-500 N m.
  shoulder: {enabled: true, torque_limit_nm: 500.0}
  elbow: {enabled: true, torque_limit_nm: 500.0}
joints:
  # ASSUMPTION as in testbed.yaml, scaled with the links (x100) so that joints stay stiff
  # relative to the links: k_x = k_y = 1e10 N/m, k_theta = 1e6 N m/rad (shoulder, elbow).
  shoulder: {kx_n_per_m: 1.0e10, ky_n_per_m: 1.0e10, ktheta_nm_per_rad: 1.0e6}
  elbow: {kx_n_per_m: 1.0e10, ky_n_per_m: 1.0e10, ktheta_nm_per_rad: 1.0e6}
  wrist: {kx_n_per_m: 1.0e10, ky_n_per_m: 1.0e10, ktheta_nm_per_rad: 0.0}
payload:
  mass_kg: 2156.4
  inertia_kg_m2: 0.0
damping:
  kind: none
controller:
  # Hybrid: the patches and both joint motors (actuators above), from a physical disturbance.
  # ASSUMPTION (our design, see README): energy weights, the first 6 modes at 1 and every other
  # mode at residual_weight, plus the tip displacement (the slowest payload mode holds
  # little energy per metre of tip motion: energy weights alone leave it), the discrete Riccati equation on all modes (modal coordinates,
  # fed back through the modal filter), R per actuator kind chosen by `auto` so that the peak
  # voltage and the peak torque of this run sit within 1 % below their limits (no saturation).
  weights: energy
  state_weight: 1.0
  input_weight: auto
  input_weight_per_v2: 1.0e-6      # the start of the auto search
  input_weight_per_n2m2: 1.0e-4
  order: modal
  modes: 6                  # the weighted modes: their energy costs 1
  residual_weight: 0.001    # every other mode's energy costs 1e-3: the design sees and does not pump them (spillover)
  tip_weight_per_m2: 1.0e6   # plus the squared tip displacement: the printed testbed's choice scaled with its stiffness (x ~100) and up x10
  modal_order: 38           # the Riccati equation on all 38 modes (the whole printed mesh, refine 1)
  design: discrete
  dt_s: 0.001
simulation:
  initial_deformation: static_tip_load   # a 0.1 m static tip deflection (a berthing load), released at t = 0
  tip_displacement_m: [0.0, 0.1]
  dt_s: 0.001
  duration_s: 60.0        # one period of the slowest (payload) mode
