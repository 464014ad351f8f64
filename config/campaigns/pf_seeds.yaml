# pf_kiel's closed loop over seeds for the terminal tails and constraint forms of docs/MPC.md's table (the
# default variants of scripts/bench_pf_seeds.py, which reads them from here). 5 variants x 16 seeds = 80 runs
# of ~15 s of CPU each (400 s simulated): ~10 min on 2 cores.
name: pf_seeds
scenario: pf_kiel
runner: inprocess
seeds: "1-16"
variants:
  "shipped: tangent tail 45 s, signed distance (7.56)": []
  "the same, indicator form (7.17)": [msv_mpc.mpc.constraint_form=indicator]
  "extrapolated tail 90 s, no terminal collision stages": [msv_mpc.mpc.terminal_cost=extrapolated,
                                                           msv_mpc.mpc.terminal_lookahead=90]
  "extrapolated tail 90 s + 2 terminal collision stages over 60 s (the former default)": [
    msv_mpc.mpc.terminal_cost=extrapolated, msv_mpc.mpc.terminal_lookahead=90,
    msv_mpc.mpc.terminal_collision_stages=2, msv_mpc.mpc.terminal_obstacle_extrapolation=true]
  "lyapunov tail, tau 180 s": [msv_mpc.mpc.terminal_cost=lyapunov, msv_mpc.mpc.terminal_tau=180]
kpis: [rms_cross_track, min_signed_distance, collision, fallbacks]
