# dp_lumped over a grid of wind speeds, each cell over 8 seeds (simulator seed s, estimator s + 1000).
name: dp_wind_grid
scenario: dp_lumped
runner: inprocess
seeds: "1-8"
grid:
  msv_sim.wind_speed: [0.0, 2.0, 4.0]
kpis: [final_position_error, position_convergence_time, heading_convergence_time, rms_est_x]
