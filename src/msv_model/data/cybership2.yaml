# CyberShip II, 1:70 model of a supply vessel (NTNU MC-Lab).
# Every number is from thesis Tab. 9.1 ("Parameters of the Cybership II MSV in (unscaled) SI units according to
# Lindegaard [97] and Skjetne [142]") unless a comment says otherwise. Where Tab. 9.1 differs from Skjetne,
# Smogeli & Fossen (2004) (e.g. Y_r = 0.11 vs -7.25, Y_|v|r = 0.08 vs -0.845, d_pr = 0.06 vs 0.08 m), the thesis's
# table is the specification (docs/MODEL.md, Sources).
name: cybership2
general:
  L_oa: 1.2          # m, length over all (Tab. 9.1; Skjetne 2004 gives 1.255)
  B: 0.5             # m, beam as printed in Tab. 9.1 (Skjetne 2004: 0.29 m); used for the footprint only
  m: 23.8            # kg
  J_zz: 1.76         # kg m^2
  x_g: 0.046         # m
added_mass:          # (5.46), Fossen sign convention (negative)
  X_udot: -2.0
  Y_vdot: -10.0
  Y_rdot: 0.0
  N_vdot: 0.0
  N_rdot: -1.0
damping:             # (5.51a), (5.54) modulus form; X_uuu adds X_uuu*u^2 to D_nl[0,0] as in Skjetne (2004)
  X_u: -0.72
  X_absu_u: -1.33
  X_uuu: -5.87
  Y_v: -0.89
  Y_absv_v: -36.47
  Y_absv_r: 0.08
  Y_r: 0.11
  Y_absr_v: -0.81
  Y_absr_r: -3.45
  N_v: 0.03
  N_absv_v: 3.96
  N_absv_r: 0.08
  N_r: -1.9
  N_absr_v: 0.13
  N_absr_r: -0.75
propeller_rudder:    # two identical units (5.68)-(5.71); port unit at l_y = -l_y_abs, starboard at +l_y_abs
  l_x: -0.549        # m (aft)
  l_y_abs: 0.078     # m
  k_u: 0.5           # slipstream factor (5.70)
  d_pr: 0.06         # m, propeller diameter (5.70)
  T_absn_n_pos: 3.65e-3
  T_absn_u_pos: 1.52e-4
  T_absn_n_neg: 5.10e-3
  T_absn_u_neg: 4.56e-2
  L_delta_pos: 6.43
  L_absdelta_delta_pos: 5.84
  L_delta_neg: 3.20
  L_absdelta_delta_neg: 2.34
  omega_max: 33.0    # shaft speed bound (units of Tab. 9.1)
  omega_min: -33.0
  omega_rate_max: 15.0   # per second
  delta_max: 0.6108652381980153    # 35 deg
  delta_min: -0.6108652381980153
  delta_rate_max: 0.12217304763960307   # 7 deg/s
tunnel_thruster:     # (5.67)
  l_x: 0.466
  l_y: 0.0
  T_absn_n: 1.57e-4
  omega_max: 83.0
  omega_min: -83.0
  omega_rate_max: 25.0
environment:
  rho_water: 1000.0  # kg/m^3, fresh water of the MC-Lab basin (as in Skjetne 2004 / colav-simulator); (5.70)
  rho_air: 1.224     # kg/m^3, "air at 20 C" as in Fossen's MSS blendermann94.m / isherwood72.m
wind:                # (5.56). Not published for CyberShip II (docs/MODEL.md, Sources).
  # Coefficients: Blendermann (1994) row "offshore supply vessel" reduced to the simplified form (5.56)
  # (c_x ~ 0.55 head-on, c_y ~ 0.9, c_n ~ 0.12; docs/MODEL.md, Sources).
  c_x: 0.55
  c_y: 0.90
  c_n: 0.12
  # Projected areas: own estimate for the 1:70 model: frontal = real beam 0.29 m x 0.20 m freeboard+deckhouse,
  # lateral = L_oa 1.2 m x 0.18 m mean height. Assumption, documented in docs/MODEL.md.
  A_t: 0.058         # m^2, transversal (frontal) projected area
  A_l: 0.216         # m^2, lateral projected area
