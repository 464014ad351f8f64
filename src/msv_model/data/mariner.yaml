# Mariner-class cargo ship, 3-DOF manoeuvring model (thesis (10.1), Tab. 10.1).
# Source of the numbers: thesis Tab. 10.1 (after Chislett & Stroem-Tejsen 1965, PMM tests, HyA Lyngby Hy-5),
# cross-checked against Fossen's MSS mariner.m (MIT); where they differ the thesis wins:
#   Y_rdot  -9.34e-5 (mariner.m: -9.354e-5), N_vdot 4.65e-5 (mariner.m: 4.646e-5);
#   Y_vdd   -4e-5: Tab. 10.1 prints "-4e5", an obvious typo for -4e-5 (the value in mariner.m).
# All hydrodynamic coefficients, m, Izz, xg are "prime" (dimensionless, Fossen's prime system I:
# forces / (1/2 rho L^2 U^2), moments / (1/2 rho L^3 U^2), masses / (1/2 rho L^3), inertia / (1/2 rho L^5)).
name: mariner
actuator_names: [rudder]
# Rudder angle delta in rad, sign as in the force polynomials of Tab. 10.1 used directly in (10.1):
# Y_delta > 0, N_delta < 0, i.e. a POSITIVE delta turns the ship to PORT (negative yaw rate r in FRD).
# (mariner.m flips the sign of its input, delta_c = -u_i; we do not: the thesis feeds delta itself to tau.)
u_min_deg: [-30.0]          # (10.2)
u_max_deg: [30.0]           # (10.2)
u_rate_max_deg: [5.0]       # (10.2), deg/s
u0: 7.7175                  # service speed, m/s (15 kn, mariner.m default U0)
rho_water: 1025.0           # kg/m^3, used only to scale external (wind) forces into the prime system; UNVERIFIED
                            # which density the prime coefficients were made with (1000 or 1025), see reference/mariner.md
geometry:
  L_oa: 160.93              # m, Tab. 10.1 (Sec. 10.1.2 once prints 169.93: typo)
  beam: 23.17               # m, Tab. 10.1
  # Wind (5.56). The thesis gives no areas or coefficients for the Mariner. OWN ESTIMATES, documented:
  # A_t = beam x 14 m above-water height (hull freeboard ~6 m + midship superstructure ~8 m),
  # A_l = L_oa x 10 m mean above-water lateral height; c_x, c_y, c_n = 0.5, 0.7, 0.08 (Fossen 2011 p. 191 values,
  # docs/MODEL.md, Sources); rho_a = 1.224 kg/m^3 (air at 20 degC, as MSS blendermann94/isherwood72).
  A_t: 324.4                # m^2
  A_l: 1609.3               # m^2
  c_x: 0.5
  c_y: 0.7
  c_n: 0.08
  rho_air: 1.224            # kg/m^3
# Footprint (convex polygon in body FRD, m, about the CO): a pointed-bow pentagon of L_oa x beam (bow, starboard
# shoulder at x = 50 m, starboard stern, port stern, port shoulder), used by the MPC collision constraints (7.3) and
# the evaluation. Vertices are counter-clockwise in (x, y) coordinates (positive shoelace area).
footprint:
  - [80.465, 0.0]
  - [50.0, 11.585]
  - [-80.465, 11.585]
  - [-80.465, -11.585]
  - [50.0, -11.585]
mass:                       # prime
  m: 798.0e-5
  Izz: 39.2e-5
  xg: -0.023
added_mass:                 # prime, Tab. 10.1
  X_udot: -42.0e-5
  Y_vdot: -748.0e-5
  Y_rdot: -9.34e-5
  N_vdot: 4.65e-5
  N_rdot: -43.8e-5
surge:                      # X' polynomial, Tab. 10.1
  X_u: -184.0e-5
  X_uu: -110.0e-5
  X_uuu: -215.0e-5
  X_vv: -899.0e-5
  X_rr: 18.0e-5
  X_rv: 798.0e-5
  X_dd: -95.0e-5
  X_udd: -190.0e-5
  X_vd: 93.0e-5
  X_uvd: 93.0e-5
sway:                       # Y' polynomial, Tab. 10.1
  Y_0: -4.0e-5
  Y_0u: -8.0e-5
  Y_0uu: -4.0e-5
  Y_v: -1160.0e-5
  Y_r: -499.0e-5
  Y_vvv: -8078.0e-5
  Y_vvr: 15356.0e-5
  Y_vu: -1160.0e-5
  Y_ru: -499.0e-5
  Y_d: 278.0e-5
  Y_ddd: -90.0e-5
  Y_ud: 556.0e-5
  Y_uud: 278.0e-5
  Y_vdd: -4.0e-5
  Y_vvd: 1190.0e-5
yaw:                        # N' polynomial, Tab. 10.1
  N_0: 3.0e-5
  N_0u: 6.0e-5
  N_0uu: 3.0e-5
  N_v: -264.0e-5
  N_r: -166.0e-5
  N_vvv: 1636.0e-5
  N_vvr: -5483.0e-5
  N_vu: -264.0e-5
  N_ru: -166.0e-5
  N_d: -139.0e-5
  N_ddd: 45.0e-5
  N_ud: -278.0e-5
  N_uud: -139.0e-5
  N_vdd: 13.0e-5
  N_vvd: -489.0e-5
