# The question of the thesis's Fig. 10.2 asked over seeds: does the form of the dual collision constraint
# (Tab. 7.1) change how well pf_kiel follows its path and how close it passes the traffic? The four forms of
# Fig. 10.2 x 16 seeds = 64 runs of the full 400 s pf_kiel in process: ~10-20 s of CPU each, ~10 min on 2 cores.
name: pf_forms
scenario: pf_kiel
runner: inprocess
seeds: "1-16"
variants:
  "indicator (7.17)": [msv_mpc.mpc.constraint_form=indicator]
  "distance (7.39)": [msv_mpc.mpc.constraint_form=distance]
  "signed distance [161]": [msv_mpc.mpc.constraint_form=signed_distance_unit_norm]
  "signed distance (7.56)": [msv_mpc.mpc.constraint_form=signed_distance]
kpis: [rms_cross_track, min_signed_distance, collision, fallbacks, solve_time_median_ms, solve_time_p95_ms]
