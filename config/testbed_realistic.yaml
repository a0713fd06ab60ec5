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
  shoulder: {enabled: false, torque_limit_nm: 500.0}
  elbow: {enabled: false, torque_limit_nm: 500.0}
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
  weights: energy
  state_weight: 1.0
  input_weight: fixed
  input_weight_per_v2: 1.0e-6
  order: modal
  modes: 6
  design: discrete
  dt_s: 0.001
simulation:
  initial_deformation: paper_text
  dt_s: 0.001
  duration_s: 20.0
