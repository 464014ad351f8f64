# Predictive path following of the Mariner in the Kiel Canal among AIS traffic: thesis Tab. 10.2 (Sec. 10.1-10.2).
# Local frame: NED about the geodetic origin = the initial position 54.36658 N, 10.13914 E (h = 0); the waypoints
# below are msv_model.frames.geodetic_to_ned of the Tab. 10.2 waypoints about it. The traffic is the generated log
# src/msv_ais_bridge/data/pf_kiel_traffic.nmea (scripts/make_traffic.py; true tracks in pf_kiel_traffic_truth.csv).
# Lockstep runs are reproducible: the MPC's CPU budget is raised so that a solve ends on its iterations / tolerance,
# not on the machine's load (docs/MPC.md), and the simulator / MPC wait long enough for a slow solve.
scenario:
  name: pf_kiel
  description: "Mariner path following with NMPC + dual collision avoidance + culling, EKF, AIS traffic (Tab. 10.2)"
  final_time: 400.0
  family: pf
  mode: lockstep
  nodes:
    - {name: msv_sim, executable: msv-sim, use_sim_time: false}   # the clock source itself
    - {name: msv_estimator, executable: msv-estimator}
    - {name: msv_guidance, executable: msv-guidance, use_sim_time: false}   # publishes latched data only
    - {name: msv_ais_bridge, executable: msv-ais-bridge}
    - {name: msv_mpc, executable: msv-mpc}
  record: true
  summary: msv_tools.summary:summarize_pf   # KPIs of Sec. 10.2 (RMS cross-track error, clearance, culling)
# Values several nodes must agree on, written once (msv_tools.scenario.SHARED: u0 -> the simulator's, the
# estimator's and the allocation's u0; pose_period -> the simulator's pose_period and the estimator's dt_y).
shared:
  u0: [0.0]  # rudder midships
  pose_period: 0.05  # Delta t_y = Delta t_ekf (Tab. 10.2)
parameters:
  msv_sim:
    ros__parameters:
      vessel: mariner
      dt: 0.05                             # = Delta t_ekf (Tab. 10.2), one MPC answer per step
      x0: [0.0, 0.0, -1.3089969389957472, 7.7175, 0.0, 0.0]   # Tab. 10.2: origin, psi = -75 deg, u = u0, v = r = 0
      wind_mode: RANDOM                    # Sec. 10.1.1: V_w,t ~ W(2, 1), beta_w,t ~ N(pi, 10 deg)
      wind_speed: 2.0                      # Weibull scale
      wind_weibull_shape: 1.0
      wind_direction: 3.141592653589793    # normal mean
      wind_direction_std: 0.17453292519943295
      wind_resample_period: 1.0
      pose_std: [3.87, 3.87, 0.32]         # Tab. 10.2 sqrt(R_c,eta)
      wind_sensor: false
      lockstep_timeout: 10.0               # s (wall): longer than the MPC's CPU budget below
      seed: 1
  msv_estimator:
    ros__parameters:
      vessel: mariner
      model: MARINER                       # Sec. 10.1.3: standard EKF, N_iekf = 1, no adaptation, dt 0.05 s
      x0: [0.0, 0.0, -1.3089969389957472, 7.7175, 0.0, 0.0]
      r_pose_std: [3.87, 3.87, 0.32]       # Tab. 10.2
      sync_timeout: 0.5                    # s (wall) a tick waits for its due measurement (lockstep determinism)
      seed: 2
  msv_guidance:
    ros__parameters:
      publish_reference: false             # path following: the MPC needs only guidance/path
      # Tab. 10.2 waypoints [x_n, y_e] (NED, m) about the origin
      waypoints: [-30.054, 72.799, 21.15, -104.647, 185.9, -289.881, 210.436, -718.198, 236.084, -972.974]
  msv_ais_bridge:
    ros__parameters:
      source_type: NMEA_LOG
      source_path: ""                      # the packaged pf_kiel_traffic.nmea
      log_epoch: 1560938400.0              # t = 0 of the generated log (2019-06-19 10:00:00 UTC)
      time_offset: 0.0
      origin_lat: 54.36658                 # = the scenario origin
      origin_lon: 10.13914
      radar_range: 1500.0
      stale_timeout: 400.0                 # moored class A ships report every 180 s
      publish_rate: 1.0
  msv_mpc:
    ros__parameters:
      obstacle_timeout: 400.0              # s: >= the bridge's stale_timeout (moored ships report every 180 s)
      sync_timeout: 2.0                    # s (wall) a tick waits for its odometry: lockstep answers come from it
      obstacle_delay: 2.0                  # s: per target the newest report >= 2 s old (two 1 Hz AIS snapshots):
                                           # independent of when the bridge's snapshots arrive (lockstep repeatable)
      diagnostics_period: 0.0              # one diagnostics message per solve (pf_analysis)
      mpc.N: 13                            # Tab. 10.2
      mpc.t_hor: 32.0                      # Tab. 10.2
      mpc.sigma: 1.0                       # Tab. 10.2 timing law (10.9)
      mpc.S_diag: [800.0, 800.0, 800.0]    # Tab. 10.2 S = 100 diag(8, 8, 8)
      mpc.d_safe: 3.0                      # Tab. 10.2
      mpc.constraint_form: SIGNED_DISTANCE # Tab. 10.2: (7.56)
      mpc.solver: ipopt                    # the reference solver; fatrop is slower here and can hang (docs/MPC.md)
      mpc.culling: true
      mpc.view_angle_deg: 45.0             # Tab. 10.2 culling
      mpc.far_plane: 200.0
      mpc.side_offset: 50.0
      mpc.solid_angle_min: 15.0
      mpc.cull_backface_vessel: true       # (7.61b) as in the thesis; false solved faster here (docs/MPC.md)
      mpc.max_cpu_time: 5.0                # lockstep: a solve ends on max_iter / tolerance, not on the load
# Real-time runs (msv-launch --realtime): the MPC's CPU budget back to its default (0.5 s, a fifth of the 2.46 s
# MPC step; the 5 s above only makes lockstep solves independent of the machine's load), and the OCP solved in
# a worker thread so that every step is answered at once from the current plan (a solve never blocks the loop).
realtime_parameters:
  msv_mpc:
    ros__parameters:
      mpc.max_cpu_time: 0.5
      solve_in_background: true
