# The question of the thesis's Fig. 10.2 asked over seeds: pf_kiel's RMS cross-track error and closest pass
# for the two collision-constraint forms and two terminal tails. 4 variants x 16 seeds = 64 runs of ~15 s
# of CPU each (400 s simulated): ~8 min on 2 cores.
name: pf_forms
scenario: pf_kiel
runner: inprocess
seeds: "1-16"
variants:
  signed distance (7.56), tangent tail: []
  indicator (7.17), tangent tail: [msv_mpc.mpc.constraint_form=indicator]
  signed distance, extrapolated tail 90 s: [msv_mpc.mpc.terminal_cost=extrapolated, msv_mpc.mpc.terminal_lookahead=90]
  signed distance, lyapunov tail 180 s: [msv_mpc.mpc.terminal_cost=lyapunov, msv_mpc.mpc.terminal_tau=180]
kpis: [rms_cross_track, min_signed_distance, collision, fallbacks]
