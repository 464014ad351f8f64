# dp_lumped (Tab. 9.2) with sensor faults once the vessel holds its set-point (from ~27 s): a 2 s pose dropout,
# 1 s of 10-sigma outliers, a pose sensor frozen for 2 s and jittered stamps (the simulator's fault options,
# docs/RELIABILITY.md). Everything else as dp_lumped: same seeds, same run up to 30 s.
scenario:
  name: dp_faults
  description: "dp_lumped with a pose dropout, an outlier burst, a frozen pose sensor and stamp jitter after 30 s"
  final_time: 50.0
  family: dp
  nodes:
    - {name: msv_sim, executable: msv-sim, use_sim_time: false}   # the clock source itself
    - {name: msv_estimator, executable: msv-estimator}
    - {name: msv_guidance, executable: msv-guidance}   # reference windows follow the simulated clock
    - {name: msv_controller, executable: msv-controller}
    - {name: msv_allocation, executable: msv-allocation}
  record: true
  summary: msv_tools.summary:summarize_dp   # KPIs of Sec. 9.2 (final pose error, convergence times, RTF)
# Values several nodes must agree on, written once (msv_tools.scenario.SHARED: u0 -> the simulator's, the
# estimator's and the allocation's u0; pose_period -> the simulator's pose_period and the estimator's dt_y).
shared:
  u0: [15.0, 0.0017453292519943296, 15.0, 0.0017453292519943296, -10.0]  # Tab. 9.2 initial controls
  pose_period: 0.05  # 5 dt_ekf
parameters:
  msv_sim:
    ros__parameters:
      vessel: cybership2
      dt: 0.01
      x0: [-1.0, -1.0, 0.5235987755982988, 0.0, 0.0, 0.0]   # Tab. 9.2 [-1, -1, 30 deg, 0, 0, 0]
      wind_mode: CONSTANT
      wind_speed: 2.0                      # Tab. 9.2 V_w,t
      wind_direction: -1.5707963267948966  # Tab. 9.2 beta_w,t = -pi/2 (from the west)
      pose_std: [0.05, 0.05, 0.05]         # Tab. 9.2 sqrt(R_c,eta) = 1e-2 diag(5, 5, 5)
      wind_sensor: false
      seed: 1
      fault_pose_dropout: [30.0, 32.0]         # no pose measurement for 2 s
      fault_pose_outlier: [34.0, 35.0, 10.0]   # 1 s of 10-sigma outliers
      fault_pose_frozen: [37.0, 39.0]          # the pose sensor repeats its last value for 2 s
      fault_pose_stamp_jitter: [41.0, 45.0, 0.002]  # stamps + N(0, 2 ms) for 4 s
  msv_estimator:
    ros__parameters:
      vessel: cybership2
      model: LUMPED
      sync_timeout: 0.5                    # s (wall) a tick waits for its measurement / command (lockstep determinism)
      x0: [-1.0, -1.0, 0.5235987755982988, 0.0, 0.0, 0.0]
      seed: 2
  msv_guidance:
    ros__parameters:
      setpoints: [0.0, 0.0, 0.0, 0.0]      # [t, x_n, y_e, psi_deg]: Tab. 9.2 eta* = 0
      duration: 50.0
  msv_controller:
    ros__parameters:
      vessel: cybership2
      disturbance_feedforward: true
      sync_timeout: 0.5                    # s (wall) an odometry waits for the d_hat (and wind) of its stamp
      wind_feedforward: false
  msv_allocation:
    ros__parameters:
      vessel: cybership2
      diagnostics_period: 1.0              # counters + last values once per simulated second
      sync_timeout: 0.5                    # s (wall) a tau* waits for the odometry of its stamp
      nlp_max_cpu_time: 0.5                # the fallback ends on its iteration limit, not on the machine's load
# Real-time runs (msv-launch --realtime): an answer after its step is worth nothing, so the nonlinear fallback of
# the allocation gets a per-solve CPU limit and a wall budget below the 10 ms step (lockstep keeps them unbounded
# for determinism). Measured: the fallback runs on ~8 % of the steps of the first 5 s, 2.6 ms per IPOPT solve
# typical, up to 70 ms unbounded (scripts/bench_dp.py, real-time latency).
realtime_parameters:
  msv_allocation:
    ros__parameters:
      nlp_max_cpu_time: 0.004
      nlp_deadline: 0.004
